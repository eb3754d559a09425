"""The geometry toolkit's levelling of an unposed view and its table-footprint test."""

from __future__ import annotations

import numpy as np
import pytest

from robot_io.geometry import is_rigid, level_pose, look_at, over_footprint


def _table_seen_from(T_world_cam: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A 1 m table at z = 0 with a 10 cm box on it, in the camera's frame [M, 3]."""
    table = np.c_[rng.uniform(-0.5, 0.5, (4000, 2)), rng.normal(0.0, 0.002, 4000)]
    box = np.c_[rng.uniform(-0.05, 0.05, (400, 2)), rng.uniform(0.0, 0.1, 400)]
    p_world = np.concatenate([table, box])
    T_cam_world = np.linalg.inv(T_world_cam)
    return p_world @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]


@pytest.mark.parametrize("tilt_m", [0.0, 0.3])
def test_level_pose_puts_the_table_at_z0_with_the_camera_above(tilt_m: float) -> None:
    rng = np.random.default_rng(0)
    T_true = look_at(np.array([tilt_m, 0.1, 0.6]), np.zeros(3))  # 0.6 m above, looking down
    pts = _table_seen_from(T_true, rng)
    T = level_pose(pts)
    assert is_rigid(T)
    p_world = pts @ T[:3, :3].T + T[:3, 3]
    table = p_world[:4000]
    assert abs(np.median(table[:, 2])) < 0.002  # the table is z = 0 ...
    assert np.percentile(p_world[4000:, 2], 95) > 0.08  # ... and the box stands up from it
    assert T[2, 3] == pytest.approx(0.6, abs=0.01)  # the camera's height above the table
    # The origin is where the optical axis meets the table: straight ahead of the camera.
    ahead = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    t = -T[2, 3] / ahead[2]
    np.testing.assert_allclose(T[:3, 3] + t * ahead, 0.0, atol=1e-6)


def test_level_pose_needs_points() -> None:
    with pytest.raises(ValueError, match="at least 3 points"):
        level_pose(np.zeros((2, 3)))


def test_over_footprint_is_the_table_hull() -> None:
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(-0.4, 0.4, (2000, 2)), np.zeros(2000)]
    up = np.array([0.0, 0.0, 1.0])
    on = np.array([[0.0, 0.0, 0.1], [0.35, -0.35, 0.3]])  # over the table, at any height
    off = np.array([[0.5, 0.0, 0.05], [0.0, -0.6, 0.0]])  # beside it
    got = over_footprint(np.concatenate([on, off]), table, up)
    assert got.tolist() == [True, True, False, False]
    # A support with no area (a line of points) holds nothing up.
    line = np.c_[np.linspace(0, 1, 50), np.zeros(50), np.zeros(50)]
    assert not over_footprint(on, line, up).any()
