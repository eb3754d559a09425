"""Save / load a :class:`GaussianScene` as a standard 3DGS ``.ply`` plus a JSON sidecar.

A scene directory holds:

- ``scene.ply``: binary little-endian, one ``vertex`` element with float32 properties
  ``x y z nx ny nz f_dc_0..2 opacity scale_0..2 rot_0..3 latent_0..D-1`` (normals are
  zeros, as 3DGS writes them; ``opacity`` is the logit, ``scale_*`` the log, ``rot_*`` wxyz).
  Other splat viewers open it and ignore the latents.
- ``scene.json``: format name, version, latent dimension, decoder config, metadata.
- ``decoder.pt``: the decoder's ``state_dict`` when the scene has one.

Every file is written under a ``.tmp`` name and renamed, ``scene.json`` last, so a crash
leaves either the old scene or the new one. Values round-trip bit-exactly (float32).
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from splat.scene import GaussianScene

FORMAT = "graspsplats-scene"
VERSION = 1
PLY_NAME, JSON_NAME, DECODER_NAME = "scene.ply", "scene.json", "decoder.pt"

_BASE = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    + [f"scale_{i}" for i in range(3)]
    + [f"rot_{i}" for i in range(4)]
)
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def scene_to_ply_bytes(scene: GaussianScene) -> bytes:
    """The ``.ply`` file contents of ``scene`` (header + one packed float32 record per
    Gaussian, built as a numpy structured array)."""
    d = scene.latent_dim
    names = _BASE + [f"latent_{i}" for i in range(d)]
    n = len(scene)
    cols = np.zeros((n, len(names)), dtype="<f4")

    def put(start: int, t: torch.Tensor) -> None:
        a = t.detach().to("cpu", torch.float32).numpy().reshape(n, -1)
        cols[:, start : start + a.shape[1]] = a

    put(0, scene.means)  # normals (3:6) stay zero
    put(6, scene.sh_dc)
    put(9, scene.opacity_logits)
    put(10, scene.log_scales)
    put(13, scene.quats)
    if d:
        put(17, scene.latents)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment {FORMAT} v{VERSION}\n"
        f"element vertex {n}\n"
        + "".join(f"property float {name}\n" for name in names)
        + "end_header\n"
    )
    # A C-contiguous [n, P] float32 array has exactly the layout of the structured record.
    return header.encode("ascii") + cols.tobytes()


def _parse_header(path: Path, raw: bytes) -> tuple[np.dtype, int, int]:
    """(vertex dtype, vertex count, byte offset of the data) of a binary .ply."""
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a .ply file (no 'ply' magic / 'end_header')")
    nl = raw.find(b"\n", end)
    offset = nl + 1 if nl >= 0 else len(raw)
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt, count, props, element = None, None, [], None
    for line in lines:
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            element = parts[1]
            if element == "vertex":
                count = int(parts[2])
            elif count is None:
                raise ValueError(f"{path}: element {element!r} before 'vertex' is not supported")
        elif parts[0] == "property" and element == "vertex":
            if parts[1] == "list":
                raise ValueError(f"{path}: list property {parts[-1]!r} in vertex element")
            if parts[1] not in _PLY_TYPES:
                raise ValueError(f"{path}: unknown property type {parts[1]!r}")
            props.append((parts[2], "<" + _PLY_TYPES[parts[1]]))
    if fmt != "binary_little_endian":
        raise ValueError(f"{path}: format {fmt!r} not supported (need binary_little_endian)")
    if count is None:
        raise ValueError(f"{path}: no 'element vertex' in header")
    return np.dtype(props), count, offset


def ply_bytes_to_arrays(path: Path, raw: bytes) -> dict[str, np.ndarray]:
    """Property name -> float32 column [N] of a binary little-endian .ply."""
    dtype, count, offset = _parse_header(path, raw)
    need = offset + count * dtype.itemsize
    if len(raw) < need:
        raise ValueError(
            f"{path}: truncated: header says {count} vertices ({need} bytes), file has {len(raw)}"
        )
    rec = np.frombuffer(raw, dtype=dtype, count=count, offset=offset)
    return {name: np.ascontiguousarray(rec[name], dtype=np.float32) for name in dtype.names}


def save_scene(scene: GaussianScene, directory: str | Path) -> Path:
    """Write ``scene`` into ``directory`` (created); returns the path of ``scene.ply``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "gaussians": len(scene),
        "latent_dim": scene.latent_dim,
        "color_encoding": "sh_dc (rgb = clamp(0.5 + 0.28209479177387814 * f_dc, 0, 1))",
        "decoder": None,
        "metadata": scene.metadata,
    }
    try:
        json.dumps(scene.metadata)
    except TypeError as e:
        raise ValueError(f"save_scene: scene.metadata is not JSON-serialisable: {e}") from e
    if scene.decoder is not None:
        if not scene.decoder_config:
            raise ValueError(
                "save_scene: the scene has a decoder but no decoder_config; attach it with "
                "scene.set_decoder(module, **constructor_kwargs) so it can be rebuilt"
            )
        meta["decoder"] = {**scene.decoder_config, "file": DECODER_NAME}
        state = {k: v.detach().cpu() for k, v in scene.decoder.state_dict().items()}
        tmp = directory / (DECODER_NAME + ".tmp")
        torch.save(state, tmp)
        tmp.replace(directory / DECODER_NAME)
    elif (directory / DECODER_NAME).exists():
        (directory / DECODER_NAME).unlink()  # stale weights of an earlier scene
    ply = directory / PLY_NAME
    _atomic_write(ply, scene_to_ply_bytes(scene))
    _atomic_write(directory / JSON_NAME, json.dumps(meta, indent=2).encode())
    return ply


def _build_decoder(path: Path, cfg: dict[str, Any]) -> torch.nn.Module:
    try:
        module_name, _, qualname = cfg["class"].partition(":")
        obj: Any = importlib.import_module(module_name)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        decoder = obj(**cfg.get("kwargs", {}))
    except (KeyError, ImportError, AttributeError, TypeError) as e:
        raise ValueError(f"{path}: cannot rebuild decoder {cfg.get('class')!r}: {e}") from e
    weights = path.parent / cfg.get("file", DECODER_NAME)
    if not weights.exists():
        raise ValueError(f"{path}: decoder weights {weights} are missing")
    try:
        decoder.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
    except RuntimeError as e:
        raise ValueError(f"{weights}: decoder weights do not fit {cfg['class']}: {e}") from e
    return decoder


def load_scene(path: str | Path) -> GaussianScene:
    """Read a scene directory (or its ``scene.ply``, or any 3DGS ``.ply``).

    Without ``scene.json`` the latent dimension is the number of ``latent_*`` properties.
    Raises ValueError naming the file for NaN/inf values, missing properties, or a latent
    dimension that disagrees with ``scene.json``.
    """
    path = Path(path)
    ply = path / PLY_NAME if path.is_dir() else path
    if not ply.exists():
        raise FileNotFoundError(f"{ply}: no such scene file")
    sidecar = ply.with_name(JSON_NAME)
    meta: dict[str, Any] | None = None
    if sidecar.exists():
        try:
            meta = json.loads(sidecar.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{sidecar}: not valid JSON: {e}") from e
        if meta.get("format") != FORMAT:
            raise ValueError(f"{sidecar}: format {meta.get('format')!r}, expected {FORMAT!r}")
        if int(meta.get("version", -1)) > VERSION:
            raise ValueError(f"{sidecar}: version {meta['version']} is newer than {VERSION}")
    cols = ply_bytes_to_arrays(ply, ply.read_bytes())
    required = [n for n in _BASE if not n.startswith("n")]  # normals are optional
    missing = [n for n in required if n not in cols]
    if missing:
        raise ValueError(f"{ply}: missing vertex properties {missing}")
    d_ply = sum(1 for n in cols if n.startswith("latent_"))
    latent_names = [f"latent_{i}" for i in range(d_ply)]
    if any(n not in cols for n in latent_names):
        raise ValueError(f"{ply}: latent properties are not numbered latent_0..latent_{d_ply - 1}")
    if meta is not None and int(meta.get("latent_dim", d_ply)) != d_ply:
        raise ValueError(
            f"{ply}: has {d_ply} latent properties but {sidecar} says latent_dim="
            f"{meta['latent_dim']}"
        )
    if meta is not None and "gaussians" in meta and int(meta["gaussians"]) != len(cols["x"]):
        raise ValueError(
            f"{ply}: has {len(cols['x'])} vertices but {sidecar} says {meta['gaussians']}"
        )
    for name in required + latent_names:
        bad = ~np.isfinite(cols[name])
        if bad.any():
            raise ValueError(
                f"{ply}: property {name!r} has {int(bad.sum())} non-finite value(s) (NaN/inf), "
                f"first at vertex {int(np.argmax(bad))}"
            )

    def stack(names: list[str]) -> torch.Tensor:
        n = len(cols["x"])
        if not names:
            return torch.zeros(n, 0)
        return torch.from_numpy(np.stack([cols[k] for k in names], axis=1))

    scene = GaussianScene(
        means=stack(["x", "y", "z"]),
        quats=stack([f"rot_{i}" for i in range(4)]),
        log_scales=stack([f"scale_{i}" for i in range(3)]),
        opacity_logits=torch.from_numpy(cols["opacity"]),
        sh_dc=stack([f"f_dc_{i}" for i in range(3)]),
        latents=stack(latent_names),
        metadata=(meta or {}).get("metadata", {}),
    )
    dec_cfg = (meta or {}).get("decoder")
    if dec_cfg:
        decoder = _build_decoder(ply, dec_cfg)
        scene.decoder = decoder
        scene.decoder_config = {k: v for k, v in dec_cfg.items() if k != "file"}
    return scene
