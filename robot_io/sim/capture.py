"""Scanning the simulated tabletop through franky, as one would scan the real one."""

from __future__ import annotations

import numpy as np

from robot_io.frame import Frame
from robot_io.franky_robot import FrankyRobot, RobotConfig
from robot_io.progress import ProgressFn, no_progress
from robot_io.scan import ScanConfig, scan, scan_camera_poses
from robot_io.sim.camera import SimCamera
from robot_io.sim.world import WRIST_CAMERA, SimWorld


def scan_poses_T_base_ee(world: SimWorld, config: ScanConfig = ScanConfig()) -> np.ndarray:
    """End-effector targets [F, 4, 4] (base frame) that put the wrist camera on the scan path."""
    T_base_world = np.linalg.inv(world.T_world_base)
    T_cam_ee = np.linalg.inv(world.T_ee_wrist)
    return np.stack([T_base_world @ T @ T_cam_ee for T in scan_camera_poses(config)])


def capture_scan(
    world: SimWorld,
    config: ScanConfig = ScanConfig(),
    *,
    robot: FrankyRobot | None = None,
    robot_config: RobotConfig | None = None,
    return_home: bool = True,
    progress: ProgressFn = no_progress,
) -> list[Frame]:
    """Drive the simulated FR3 through franky along the scan path and capture every camera.

    Returns the fixed cameras' frames first, then ``config.frames`` wrist frames.
    """
    if robot is None:
        robot = FrankyRobot(robot_config or RobotConfig(hostname=world.hostname))
    home = robot.state().q
    fixed = [SimCamera(world, c.name) for c in world.config.fixed_cameras]
    frames = scan(
        robot,
        SimCamera(world, WRIST_CAMERA),
        list(scan_poses_T_base_ee(world, config)),
        fixed=fixed,
        settle_s=config.settle_s,
        progress=progress,
        sleep=lambda s: world.wait_sim(s),
    )
    if return_home:
        robot.move_joints(home)
    return frames
