"""`graspsplats build` end to end on tiny data sets, its bad inputs, and real 7-Scenes."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from app.cli import main
from robot_io.dataset import save_dataset
from robot_io.frame import Frame
from splat.build import build_scene, split_heldout, write_build
from splat.config import SplatConfig
from splat.ply import load_scene
from tests.splat.test_init import plane_frames

TINY = ["--iterations", "15", "--max-gaussians", "300", "--train-width", "32", "--quiet"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "plane"
    save_dataset(plane_frames(n=6, width=48, height=36), path)
    return path


def test_split_heldout() -> None:
    assert split_heldout(10, 4) == ([0, 1, 2, 4, 5, 6, 8, 9], [3, 7])
    assert split_heldout(3, 8) == ([0, 1], [2])
    assert split_heldout(1, 0) == ([0], [])
    with pytest.raises(ValueError, match=r"1 frame.*--heldout-every 0"):
        split_heldout(1, 8)


def test_cli_end_to_end(dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "scene"
    assert main(["build", str(dataset), "--out", str(out), "--heldout-every", "3", *TINY]) == 0
    report = json.loads((out / "report.json").read_text())
    assert {"gaussians", "iterations", "device", "backend", "seconds", "heldout"} <= set(report)
    assert set(report["seconds"]) >= {"init", "features", "optimise", "total"}
    assert report["iterations"] == 15 and report["device"] == "cpu"
    from splat.raster import choose_backend

    assert report["backend"] == choose_backend("auto", "cpu") in ("numba", "torch")
    h = report["heldout"]
    assert h["views"] == 2 and h["psnr"] > 10 and h["depth_median_abs_m"] < 0.05
    scene = load_scene(out)
    assert len(scene) == report["gaussians"] <= 300
    assert not list(tmp_path.glob(".scene*"))  # no temporary folders left
    # Rebuilding into the same folder replaces it.
    assert main(["build", str(dataset), "--out", str(out), *TINY]) == 0
    assert "held-out PSNR" in capsys.readouterr().err


def test_cli_progress_bar(dataset: Path, tmp_path: Path, capsys) -> None:
    args = ["build", str(dataset), "--out", str(tmp_path / "s"), *TINY[:-1]]
    assert main(args) == 0
    assert "optimise [" in capsys.readouterr().err


def test_unavailable_device_fails_before_work(tmp_path: Path, capsys) -> None:
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    missing = tmp_path / "does-not-exist"
    rc = main(["build", str(missing), "--out", str(tmp_path / "o"), "--device", "cuda"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "CUDA is not available" in err and "does-not-exist" not in err
    assert not (tmp_path / "o").exists()


def test_one_frame_and_invalid_depth(tmp_path: Path, capsys) -> None:
    one = save_dataset(plane_frames(n=1, width=48, height=36), tmp_path / "one")
    assert main(["build", str(one), "--out", str(tmp_path / "o1"), *TINY]) == 1
    assert "1 frame" in capsys.readouterr().err
    assert not (tmp_path / "o1").exists()
    # ... but it trains with --heldout-every 0.
    assert (
        main(["build", str(one), "--out", str(tmp_path / "o2"), "--heldout-every", "0", *TINY]) == 0
    )
    frames = [
        Frame(f.rgb, np.zeros_like(f.depth), f.K, f.T_world_cam)
        for f in plane_frames(n=3, width=48, height=36)
    ]
    with pytest.raises(ValueError, match="valid depth"):
        build_scene(frames, SplatConfig(iterations=1))
    assert not (tmp_path / "o3").exists()


def test_write_build_refuses_foreign_folder(tmp_path: Path) -> None:
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "precious.txt").write_text("x")
    r = build_scene(
        plane_frames(n=3, width=32, height=24),
        SplatConfig(iterations=2, max_gaussians=100, train_max_width=32),
    )
    with pytest.raises(ValueError, match="non-empty folder"):
        write_build(foreign, r.scene, r.report)
    assert (foreign / "precious.txt").exists()


def _seven_scenes() -> Path | None:
    env = os.environ.get("GRASPSPLATS_SHARED_DATA")
    root = Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"
    p = root / "7scenes_redkitchen_a"
    return p if p.is_dir() else None


@pytest.mark.slow
@pytest.mark.skipif(_seven_scenes() is None, reason="shared 7-Scenes data absent")
def test_real_7scenes_tiny(tmp_path: Path) -> None:
    from robot_io.importers import import_7scenes

    ds = import_7scenes(_seven_scenes(), stride=15, max_frames=10)
    cfg = SplatConfig(iterations=40, max_gaussians=3000, train_max_width=48, heldout_every=5)
    r = build_scene(ds.frames, cfg)
    h = r.report["heldout"]
    assert h["views"] == 2
    # Tiny settings: only sanity bounds (the benchmark measures the real figures).
    assert h["psnr"] > 12 and h["depth_median_abs_m"] < 0.1
    write_build(tmp_path / "s", r.scene, r.report)
    assert len(load_scene(tmp_path / "s")) == r.report["gaussians"]
