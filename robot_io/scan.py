"""Scanning: drive the arm along a smooth path above the table and capture posed frames.

The path is a piecewise-cubic Bézier curve through waypoints on an arc above the workspace;
at each capture pose the wrist camera looks at the workspace centre. The arm stops at each
capture pose before the frame is taken, as one would on hardware to avoid motion blur.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_io.camera import Camera
from robot_io.frame import Frame
from robot_io.geometry import look_at
from robot_io.progress import ProgressFn, no_progress


@dataclass(frozen=True)
class ScanConfig:
    """Where the wrist camera goes during a scan (world frame, metres)."""

    frames: int = 30  # wrist frames to capture
    target_m: tuple[float, float, float] = (0.5, 0.0, 0.0)  # point every view looks at [m]
    height_m: float = 0.44  # camera height above the target [m]
    # Semi-axes of the elliptic arc of waypoints round the target [m]: shorter towards the
    # robot, where the elbow would otherwise fold to its joint limit.
    radius_xy_m: tuple[float, float] = (0.15, 0.24)
    # The arc runs round the near (robot) side: the far side is beyond a comfortable reach.
    arc_deg: tuple[float, float] = (60.0, 300.0)  # arc extent, 0° = the far (+x) side [deg]
    waypoints: int = 7  # waypoints the Bézier curve passes through
    wave_m: float = 0.05  # height wobble between waypoints, for parallax [m]
    settle_s: float = 0.15  # wait after each stop before capturing [s]
    # Extra wrist views of each cabinet's front (drawer and handle), taken after the arc:
    # the arc looks down at the workspace and never sees a front that faces the robot. Only
    # the simulated scan knows where the cabinets are (robot_io.sim.capture); 0 = none.
    front_views: int = 0
    front_distance_m: float = 0.28  # camera distance in front of the cabinet front [m]
    front_height_m: float = 0.16  # camera height above the front's centre [m]


def bezier_through(points: np.ndarray, samples: int) -> np.ndarray:
    """A C¹ piecewise-cubic Bézier curve through ``points`` [K, 3], sampled at ``samples`` [S, 3].

    Control points come from Catmull–Rom tangents, so the curve passes through every
    waypoint; samples are spaced evenly in arc length.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or len(p) < 2:
        raise ValueError(f"need at least two waypoints of shape [K, 3], got {p.shape}")
    tangents = np.gradient(p, axis=0)
    dense = []
    for i in range(len(p) - 1):
        b0, b3 = p[i], p[i + 1]
        b1, b2 = b0 + tangents[i] / 3, b3 - tangents[i + 1] / 3
        t = np.linspace(0, 1, 64, endpoint=False)[:, None]
        dense.append(
            (1 - t) ** 3 * b0 + 3 * (1 - t) ** 2 * t * b1 + 3 * (1 - t) * t**2 * b2 + t**3 * b3
        )
    dense.append(p[-1:])
    d = np.concatenate(dense)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(d, axis=0), axis=1))])
    u = np.linspace(0, s[-1], samples)
    return np.stack([np.interp(u, s, d[:, k]) for k in range(3)], axis=1)


def scan_camera_poses(config: ScanConfig = ScanConfig()) -> np.ndarray:
    """``T_world_cam`` [frames, 4, 4] of the wrist camera along the scan path."""
    c = np.asarray(config.target_m, dtype=np.float64)
    a = np.radians(np.linspace(*config.arc_deg, config.waypoints))
    wave = config.wave_m * np.cos(np.arange(config.waypoints) * math.pi)
    way = np.stack(
        [
            c[0] + config.radius_xy_m[0] * np.cos(a),
            c[1] + config.radius_xy_m[1] * np.sin(a),
            c[2] + config.height_m + wave,
        ],
        axis=1,
    )
    eyes = bezier_through(way, config.frames)
    # Image x along +x world when looking straight down (the FR3's neutral hand orientation),
    # so consecutive poses stay close to each other in joint space.
    return np.stack([look_at(e, c, up=np.array([0.0, 1.0, 0.0])) for e in eyes])


def scan(
    robot,
    wrist: Camera,
    poses_T_base_ee: Sequence[np.ndarray],
    *,
    fixed: Sequence[Camera] = (),
    settle_s: float = 0.15,
    reach_tolerance_m: float = 0.01,
    progress: ProgressFn = no_progress,
    sleep=None,
) -> list[Frame]:
    """Move ``robot`` through ``poses_T_base_ee``, capturing ``wrist`` at each stop.

    Fixed cameras are captured once before the arm moves. Returns fixed frames first, then
    the wrist frames in path order.
    """
    import time

    sleep = sleep or time.sleep
    frames = [cam.read() for cam in fixed]
    total = len(poses_T_base_ee)
    progress("scan", 0, total)
    for i, T in enumerate(poses_T_base_ee):
        robot.move(T)
        if settle_s > 0:
            sleep(settle_s)
        # Cartesian motions saturate silently at joint limits; a scan from the wrong place
        # would be mislabelled by the pose we asked for, so check where the arm really is.
        err = float(np.linalg.norm(robot.state().T_base_ee[:3, 3] - np.asarray(T)[:3, 3]))
        if err > reach_tolerance_m:
            raise RuntimeError(
                f"scan pose {i} of {total} not reached ({err * 1000:.0f} mm off): the path "
                "leaves the arm's reach; move the scan target or shrink the arc"
            )
        frames.append(wrist.read())
        progress("scan", i + 1, total)
    return frames
