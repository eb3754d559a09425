"""Calibration: hand-eye maths, the file, and the simulated board (≤ 5 mm, ≤ 0.5°)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robot_io.calibration import (
    Calibration,
    CalibrationError,
    CharucoBoard,
    board_in_sim,
    calibrate_sim,
    hand_eye,
    load_calibration,
    pose_error,
    save_calibration,
)


def _T(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_hand_eye_recovers_a_known_mount():
    rng = np.random.default_rng(0)
    T_ee_cam = _T((0.05, -0.02, 0.1), (0.06, 0.0, -0.06))
    T_base_board = _T((0.0, 0.0, 0.3), (0.5, 0.0, 0.0))
    arm, seen = [], []
    for _ in range(8):
        turn = rng.normal(0, 0.4, 3) + np.array([np.pi, 0, 0])
        T_base_ee = _T(turn, np.array([0.5, 0, 0.4]) + rng.normal(0, 0.05, 3))
        arm.append(T_base_ee)
        seen.append(np.linalg.inv(T_base_ee @ T_ee_cam) @ T_base_board)
    t_err, r_err = pose_error(hand_eye(arm, seen), T_ee_cam)
    assert t_err < 1e-5 and r_err < 1e-3
    with pytest.raises(CalibrationError, match="at least 3"):
        hand_eye(arm[:2], seen[:2])


def test_the_file_round_trips_and_is_written_atomically(tmp_path):
    cal = Calibration(
        T_world_base=_T((0, 0, 0.1), (0, 0, 0.0)),
        T_world_cam={"left": _T((1.0, 0.2, 0), (1, 0.5, 0.5))},
        T_ee_cam={"wrist": _T((0, 0, 0), (0.065, 0, -0.063))},
        K={"left": np.diag([600.0, 600.0, 1.0])},
        residual_px={"left": 0.1},
        source="test",
    )
    path = save_calibration(tmp_path / "cal" / "calibration.json", cal)
    assert [p.name for p in path.parent.iterdir()] == ["calibration.json"]  # no temp left
    back = load_calibration(path)
    np.testing.assert_allclose(back.T_world_cam["left"], cal.T_world_cam["left"], atol=1e-9)
    np.testing.assert_allclose(back.T_ee_cam["wrist"], cal.T_ee_cam["wrist"], atol=1e-9)


def test_bad_files_say_what_is_wrong(tmp_path):
    with pytest.raises(CalibrationError, match="graspsplats calibrate"):
        load_calibration(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(bad)
    data = Calibration(T_world_base=np.eye(4)).to_json()
    data["T_world_base"] = np.ones((4, 4)).tolist()
    bad.write_text(json.dumps(data))
    with pytest.raises(CalibrationError, match="T_world_base: not a rigid"):
        load_calibration(bad)


@pytest.mark.sim
def test_simulated_cameras_calibrate_to_their_true_poses(tmp_path):
    from robot_io.calibration import SIM_BOARD, SIM_BOARD_PLACEMENT
    from robot_io.franky_robot import FrankyRobot, RobotConfig
    from robot_io.sim.spec import ObjectSpec, SceneSpec
    from robot_io.sim.world import SimConfig, SimWorld

    board: CharucoBoard = SIM_BOARD
    spec = SceneSpec(objects=(ObjectSpec("toy_block", "block", xy_m=(0.3, 0.4)),))
    sim = replace(SimConfig(), board=board_in_sim(board, tmp_path, **SIM_BOARD_PLACEMENT))
    with SimWorld(spec, sim) as world:
        robot = FrankyRobot(RobotConfig(hostname=world.hostname))
        report = calibrate_sim(world, robot, board, views=6)
    assert report.views >= 5
    for name in ("left", "right", "wrist", "base"):
        t_err, r_err = report.errors[name]
        assert t_err <= 0.005 and r_err <= 0.5, (name, t_err, r_err)
    path = save_calibration(tmp_path / "calibration.json", report.calibration)
    loaded = load_calibration(path)
    assert set(loaded.T_world_cam) == {"left", "right"} and "wrist" in loaded.T_ee_cam
