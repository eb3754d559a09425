"""``graspsplats demo``: the viewer shows the robot, every frame's frustum and the cloud."""

from __future__ import annotations

import argparse
import os
import re
import socket
from pathlib import Path

import numpy as np
import pytest

from app.commands import demo
from robot_io.frame import Frame, Labels

ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    demo.add_parser(p.add_subparsers())
    return p.parse_args(["demo", *argv])


def test_defaults_bind_loopback() -> None:
    a = _parse()
    assert (a.host, a.port, a.seed, a.frames, a.scene) == ("127.0.0.1", 8080, 0, 30, None)
    assert a.passcode is None and not a.no_passcode
    assert demo.is_loopback("127.0.0.1") and demo.is_loopback("localhost")
    assert not demo.is_loopback("0.0.0.0")
    with pytest.raises(SystemExit):  # one scene source at a time
        _parse("--seed", "1", "--scene", "x.json")


def test_passcode_rules() -> None:
    from app.commands.serve import resolve_passcode

    code, generated = resolve_passcode(_parse())
    # 80 random bits: 16 base32 characters in four groups.
    assert generated and re.fullmatch(r"[a-z2-7]{4}(-[a-z2-7]{4}){3}", code), code
    assert code != resolve_passcode(_parse())[0]
    assert resolve_passcode(_parse("--passcode", "abc")) == ("abc", False)
    assert resolve_passcode(_parse("--no-passcode")) == (None, False)
    # Sharing the page with no passcode would let anyone move the robot: refused, always.
    with pytest.raises(ValueError, match="anyone on that network could move the robot"):
        resolve_passcode(_parse("--no-passcode", "--host", "0.0.0.0"))
    with pytest.raises(SystemExit):  # the hidden override is gone
        _parse("--no-passcode", "--host", "0.0.0.0", "--i-know")


def test_point_cloud_drops_robot_pixels_and_respects_budget() -> None:
    from app.viewer import frames_point_cloud

    h, w = 40, 60
    K = np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])
    ids = np.zeros((h, w), np.int32)
    ids[:, : w // 2] = 1  # left half is the robot
    labels = Labels(ids, ids, ("background", "robot"), ("background", "robot/arm"))
    f = Frame(
        rgb=np.full((h, w, 3), 200, np.uint8),
        depth=np.full((h, w), 1.0, np.float32),
        K=K,
        T_world_cam=np.eye(4),
        labels=labels,
    )
    p, c = frames_point_cloud([f], stride=1, voxel_m=0.0)
    assert len(p) == h * w // 2 and np.all(p[:, 0] >= 0)  # only the right half remains
    assert c.dtype == np.uint8 and np.all(c == 200)
    p, _ = frames_point_cloud([f], stride=1, voxel_m=0.0, max_points=100)
    assert len(p) == 100
    p, _ = frames_point_cloud([f], stride=1, voxel_m=0.1)  # 2 cm pixels -> 10 cm voxels
    assert 0 < len(p) < 100


@pytest.mark.sim
@pytest.mark.slow
def test_demo_cli_serves_scans_and_exits(tmp_path) -> None:
    import subprocess
    import sys

    port = _free_port()
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "-m", "app.cli", "demo", "--port", str(port), "--frames", "2"]
    fast = ["--features", "none", "--iterations", "20", "--max-gaussians", "2000"]
    r = subprocess.run(
        [*cmd, *fast, "--no-browser-hint", "--exit-after", "0", "--runs-dir", str(tmp_path)],
        capture_output=True,
        text=True,
        # A hang guard, not a speed target: 32-38 s idle, 80 s was passed with 4-8 jobs on
        # the 2 cores.
        timeout=400,
        env=env,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert lines[0] == f"serving http://127.0.0.1:{port}"
    # No passcode given: one is generated and shown to whoever started the demo.
    codes = [ln.split(": ", 1)[1] for ln in lines if ln.startswith("operator passcode: ")]
    assert len(codes) == 1 and re.fullmatch(r"[a-z2-7]{4}(-[a-z2-7]{4}){3}", codes[0]), r.stdout
    ready = [ln for ln in lines if ln.startswith("ready:")]  # viser adds its own lines
    assert len(ready) == 1 and "Gaussians from 4 frames" in ready[0], r.stdout
