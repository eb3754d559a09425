"""Scanning the simulated tabletop through franky, as one would scan the real one."""

from __future__ import annotations

import numpy as np

from robot_io.frame import Frame
from robot_io.franky_robot import FrankyRobot, RobotConfig
from robot_io.geometry import look_at
from robot_io.progress import ProgressFn, no_progress
from robot_io.scan import ScanConfig, scan, scan_camera_poses
from robot_io.sim.camera import SimCamera
from robot_io.sim.objects import sizes_of
from robot_io.sim.world import WRIST_CAMERA, SimWorld


def front_camera_poses(world: SimWorld, config: ScanConfig = ScanConfig()) -> np.ndarray:
    """``T_world_cam`` [K, 4, 4]: ``config.front_views`` views of each cabinet's front from
    the robot's side (the drawer opens along the cabinet's local +x), spread sideways
    by ±5 cm when there are several, looking at the front's centre."""
    poses = []
    if config.front_views < 1:
        return np.zeros((0, 4, 4))
    for obj in world.spec.objects:
        if obj.type != "cabinet":
            continue
        s = sizes_of(obj.type, obj.size)
        T = world.object_pose(obj.name)
        R, o = T[:3, :3], T[:3, 3]
        centre = o + R @ np.array([s["depth_m"] / 2, 0.0, s["height_m"] / 2])
        out, side = R[:, 0], R[:, 1]
        offsets = np.linspace(-0.05, 0.05, config.front_views) if config.front_views > 1 else [0]
        for dy in offsets:
            eye = centre + config.front_distance_m * out + dy * side
            eye[2] += config.front_height_m
            poses.append(look_at(eye, centre, up=np.array([0.0, 0.0, 1.0])))
    return np.stack(poses) if poses else np.zeros((0, 4, 4))


def scan_poses_T_base_ee(world: SimWorld, config: ScanConfig = ScanConfig()) -> np.ndarray:
    """End-effector targets [F, 4, 4] (base frame) that put the wrist camera on the scan path,
    then in front of each cabinet (``config.front_views``)."""
    T_base_world = np.linalg.inv(world.T_world_base)
    T_cam_ee = np.linalg.inv(world.T_ee_wrist)
    cams = np.concatenate([scan_camera_poses(config), front_camera_poses(world, config)])
    return np.stack([T_base_world @ T @ T_cam_ee for T in cams])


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

    Returns the fixed cameras' frames first, then ``config.frames`` wrist frames, then the
    ``config.front_views`` views of each cabinet front.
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
