"""``graspsplats demo``: the viewer shows the robot, every frame's frustum and the cloud."""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import urllib.request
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
    assert demo.is_loopback("127.0.0.1") and demo.is_loopback("localhost")
    assert not demo.is_loopback("0.0.0.0")
    with pytest.raises(SystemExit):  # one scene source at a time
        _parse("--seed", "1", "--scene", "x.json")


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
def test_demo_scene_after_a_small_scan() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.viewer import ScanViewer, make_server, server_url
    from robot_io.scan import ScanConfig
    from robot_io.sim.capture import capture_scan
    from robot_io.sim.spec import random_spec
    from robot_io.sim.world import SimConfig, SimWorld

    n_wrist = 4
    events: list[str] = []
    with SimWorld(random_spec(0), SimConfig()) as world:
        server = make_server("127.0.0.1", _free_port())
        viewer = ScanViewer(
            server,
            lambda progress: capture_scan(world, ScanConfig(frames=n_wrist), progress=progress),
            read_q=world.joint_positions,
            T_world_base=world.T_world_base,
            on_event=lambda kind, state: events.append(kind),
        ).start()
        try:
            # The robot is there before any scan, and the page is served.
            assert viewer.state.robot
            assert len(viewer.robot.joint_names) == 8
            url = server_url(server)
            with urllib.request.urlopen(url, timeout=10) as r:
                assert r.status == 200
                assert b"<html" in r.read(4096).lower()

            viewer.request_scan()
            viewer.request_scan()  # a second click while scanning is ignored
            assert viewer.wait_idle(75.0), "scan did not finish in time"
            s = viewer.state
            assert s.error is None, s.error
            n_frames = len(world.config.fixed_cameras) + n_wrist
            assert (s.scans_done, s.frames, s.frusta) == (1, n_frames, n_frames)
            assert s.status.startswith("ready:")
            assert f"/world/cameras/wrist/{n_wrist - 1}" in s.frusta_names
            assert "/world/cameras/left/0" in s.frusta_names
            assert viewer.cloud is not None and viewer.cloud.name == "/world/cloud"
            assert 1000 < s.points <= 300_000
            assert len(viewer.cloud.points) == s.points
            assert events.count("ready") == 1 and "progress" in events
            # The arm moved during the scan and the live pose followed it.
            assert viewer.joints is not None and viewer.joints.error is None
            assert viewer.joints.updates > 1

            if shutil.which("chromium"):
                from scripts.screenshot import screenshot

                png = screenshot(
                    url, ARTIFACTS / "demo.png", wait_s=6.0, width=960, height=600, timeout_s=40.0
                )
                assert png.stat().st_size > 10_000
        finally:
            viewer.close()
            server.stop()


@pytest.mark.sim
@pytest.mark.slow
def test_demo_cli_serves_scans_and_exits() -> None:
    import subprocess
    import sys

    port = _free_port()
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "-m", "app.cli", "demo", "--port", str(port), "--frames", "2"]
    r = subprocess.run(
        [*cmd, "--no-browser-hint", "--exit-after", "0"],
        capture_output=True,
        text=True,
        timeout=80,
        env=env,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.splitlines()
    assert lines[0] == f"serving http://127.0.0.1:{port}"
    ready = [ln for ln in lines if ln.startswith("ready:")]  # viser adds its own lines
    assert len(ready) == 1 and ready[0].endswith("from 4 frames"), r.stdout
