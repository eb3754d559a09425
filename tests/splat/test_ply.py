"""Scene .ply + sidecar: bit-exact round trip, other readers, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from splat.features.distill import FeatureDecoder, decoder_kwargs
from splat.ply import load_scene, save_scene, scene_to_ply_bytes
from splat.scene import GaussianScene


def _scene(n: int = 50, d: int = 16) -> GaussianScene:
    g = torch.Generator().manual_seed(0)
    s = GaussianScene(
        means=torch.randn(n, 3, generator=g),
        quats=torch.randn(n, 4, generator=g),
        log_scales=torch.randn(n, 3, generator=g) - 4,
        opacity_logits=torch.randn(n, generator=g),
        sh_dc=torch.randn(n, 3, generator=g),
        latents=torch.randn(n, d, generator=g),
        metadata={"source": "test", "n": n},
    )
    return s


def test_roundtrip_bit_exact_with_decoder(tmp_path: Path) -> None:
    s = _scene()
    dec = FeatureDecoder(16, 8, hidden=4)
    s.set_decoder(dec, **decoder_kwargs(dec))
    save_scene(s, tmp_path / "sc")
    assert sorted(p.name for p in (tmp_path / "sc").iterdir()) == [
        ".graspsplats",
        "decoder.pt",
        "scene.json",
        "scene.ply",
    ]
    r = load_scene(tmp_path / "sc")
    for k, v in s.params().items():
        assert torch.equal(getattr(r, k), v), k
        assert getattr(r, k).dtype == torch.float32
    assert r.metadata == s.metadata
    assert isinstance(r.decoder, FeatureDecoder)
    for (k, a), (_, b) in zip(
        dec.state_dict().items(), r.decoder.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), k
    assert r.decoder_config == s.decoder_config
    # Also loadable from the .ply path itself.
    assert torch.equal(load_scene(tmp_path / "sc" / "scene.ply").latents, s.latents)


def test_no_decoder_zero_latents_and_overwrite(tmp_path: Path) -> None:
    s = _scene(d=0)
    save_scene(s, tmp_path)
    r = load_scene(tmp_path)
    assert r.latent_dim == 0 and r.decoder is None
    assert not list(tmp_path.glob("*.tmp"))


def test_header_is_standard_3dgs() -> None:
    raw = scene_to_ply_bytes(_scene(n=3, d=2))
    header = raw[: raw.index(b"end_header")].decode()
    assert "format binary_little_endian 1.0" in header
    props = [ln.split()[-1] for ln in header.splitlines() if ln.startswith("property")]
    assert props[:17] == [
        "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
        "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
    ]  # fmt: skip
    assert props[17:] == ["latent_0", "latent_1"]


def test_open3d_reads_positions(tmp_path: Path) -> None:
    o3d = pytest.importorskip("open3d")
    s = _scene()
    ply = save_scene(s, tmp_path)
    pcd = o3d.io.read_point_cloud(str(ply))
    assert np.allclose(np.asarray(pcd.points), s.means.numpy(), atol=1e-6)


def _rewrite(ply: Path, fn) -> None:
    raw = ply.read_bytes()
    ply.write_bytes(fn(raw))


def test_nan_is_an_error(tmp_path: Path) -> None:
    s = _scene()
    s.means[7, 1] = float("nan")
    ply = save_scene(s, tmp_path)
    with pytest.raises(ValueError, match=r"scene\.ply.*'y'.*non-finite.*vertex 7"):
        load_scene(ply)


def test_missing_property_is_an_error(tmp_path: Path) -> None:
    s = _scene(n=4, d=0)
    ply = save_scene(s, tmp_path)
    (tmp_path / "scene.json").unlink()
    # Rename rot_3 to an unknown property: same layout, missing 'rot_3'.
    _rewrite(ply, lambda raw: raw.replace(b"property float rot_3\n", b"property float other\n"))
    with pytest.raises(ValueError, match=r"scene\.ply: missing vertex properties \['rot_3'\]"):
        load_scene(ply)


def test_latent_dim_mismatch_is_an_error(tmp_path: Path) -> None:
    save_scene(_scene(d=4), tmp_path)
    meta = json.loads((tmp_path / "scene.json").read_text())
    meta["latent_dim"] = 16
    (tmp_path / "scene.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"4 latent properties.*latent_dim=16"):
        load_scene(tmp_path)


def test_truncated_and_not_ply(tmp_path: Path) -> None:
    ply = save_scene(_scene(), tmp_path)
    _rewrite(ply, lambda raw: raw[:-10])
    with pytest.raises(ValueError, match="truncated"):
        load_scene(ply)
    bad = tmp_path / "x.ply"
    bad.write_bytes(b"hello")
    with pytest.raises(ValueError, match=r"not a \.ply"):
        load_scene(bad)
    with pytest.raises(FileNotFoundError):
        load_scene(tmp_path / "nope")


def test_decoder_without_config_is_refused(tmp_path: Path) -> None:
    s = _scene()
    s.decoder = FeatureDecoder(16, 2)
    with pytest.raises(ValueError, match="set_decoder"):
        save_scene(s, tmp_path)
