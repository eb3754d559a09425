"""``graspsplats serve --source FOLDER --auto`` on a single RGB-D frame, in one command: it
builds with nothing held out, and its object proposals find the objects on the table.

The real frame (GraspNet's example) is read from the shared data beside the repository
(``$GRASPSPLATS_SHARED_DATA``); those tests skip when it is absent.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from app.benches.build import shared_data_root
from app.cli import main
from robot_io.geometry import look_at

FAST = ["--iterations", "5", "--port", "0", "--no-passcode", "--exit-after", "0"]
QUIET = ["--no-browser-hint", "--no-plan-pictures"]


def _serve(source: Path | str, tmp_path: Path, *extra: str) -> int:
    runs = ["--runs-dir", str(tmp_path / "runs")]
    return main(["serve", "--source", str(source), *extra, *FAST, *QUIET, *runs])


def _unposed_frame(folder: Path) -> Path:
    """color.png + depth.png (mm) + K.txt of a 10 cm box on a table, seen from 0.5 m at a
    slant, with no pose: the layout of a single RealSense capture."""
    h, w, f = 48, 64, 60.0
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    T = look_at(np.array([0.15, 0.1, 0.5]), np.zeros(3))
    v, u = np.mgrid[0:h, 0:w]
    rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u, float)], -1)
    d = rays @ T[:3, :3].T  # [h, w, 3] world directions, camera-z component 1
    depth = -T[2, 3] / d[..., 2]  # onto the table, z = 0
    top = (0.1 - T[2, 3]) / d[..., 2]  # onto the box's top, z = 0.1
    p_top = T[:3, 3] + top[..., None] * d
    on_box = np.all(np.abs(p_top[..., :2]) < 0.05, -1)
    depth = np.where(on_box, top, depth)
    rgb = np.where(on_box[..., None], [200, 30, 30], [30, 120, 60]).astype(np.uint8)
    folder.mkdir()
    cv2.imwrite(str(folder / "color.png"), rgb[..., ::-1])
    cv2.imwrite(str(folder / "depth.png"), np.round(depth * 1000).astype(np.uint16))
    np.savetxt(folder / "K.txt", K)
    return folder


def test_serve_auto_builds_a_single_unposed_frame(tmp_path: Path, capsys) -> None:
    frame = _unposed_frame(tmp_path / "frame")
    assert _serve(frame, tmp_path, "--auto") == 0
    out = capsys.readouterr()
    assert "Gaussians from 1 frame, no view held out to evaluate it" in out.out, out.err
    assert "failed" not in out.err


def test_serve_names_a_source_that_is_not_there(tmp_path: Path, capsys) -> None:
    missing = tmp_path / "no-such-capture"
    assert _serve(missing, tmp_path, "--auto") == 1
    err = capsys.readouterr().err
    assert f"--source {missing}:" in err and "Traceback" not in err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert _serve(empty, tmp_path, "--auto") == 1
    err = capsys.readouterr().err
    assert f"{empty}: not a recognised data set" in err and "Traceback" not in err
    runs = tmp_path / "runs"  # a start that failed leaves no run folder behind
    assert not runs.exists() or not any(runs.iterdir()), sorted(runs.iterdir())


# --- the real frame ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def graspnet() -> Path:
    root = shared_data_root() / "graspnet_example"
    if not (root / "depth.png").is_file():
        pytest.skip(f"real data absent: {root}")
    return root


def test_serve_auto_on_the_graspnet_frame(graspnet: Path, tmp_path: Path, capsys) -> None:
    assert _serve(graspnet, tmp_path, "--auto") == 0
    assert "from 1 frame, no view held out" in capsys.readouterr().out


@pytest.mark.slow  # a 100-iteration build: 13 s at load 3 after warm-up, 32 s alone at load 7
def test_proposals_on_the_graspnet_frame_are_its_objects(graspnet: Path) -> None:
    """Nine objects lie on the table (meta.mat's poses); the robot's base beside it is none.
    Before the frame was levelled, proposals looked "up" into the table and found 2-3
    fragments near the image's edge."""
    from scipy.io import loadmat

    from app.engine import AppConfig, Engine
    from app.sources import DatasetSource

    config = AppConfig()
    config = replace(config, splat=replace(config.splat, iterations=100))  # seconds, not a minute
    with Engine(DatasetSource(graspnet), config) as eng:
        eng.scan()
        eng.build()
        props = eng.submit("propose_objects").result()
        T = eng.frames[0].T_world_cam
        means = eng.scene.means.detach().numpy()
    centres_cam = loadmat(str(graspnet / "meta.mat"))["poses"][:, 3, :].T  # [9, 3]
    centres = centres_cam @ T[:3, :3].T + T[:3, 3]
    assert 6 <= len(props) <= 12
    found: set[int] = set()
    for p in props:
        members = means[p.indices.numpy()]
        near = np.linalg.norm(members[:, None] - centres[None], axis=2).min(0) < 0.04  # [9]
        found |= set(np.nonzero(near)[0].tolist())
        assert near.sum() <= 2, f"{p.text} runs over {near.sum()} objects"
        # On an object, not on the robot's base: the largest box is 21 x 16 x 6 cm.
        centroid = np.asarray(p.info["centroid_m"])
        assert np.linalg.norm(centres - centroid, axis=1).min() < 0.12, p.info
    assert len(found) >= 6, f"objects found: {sorted(found)} of 9"
