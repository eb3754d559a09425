"""Person-like motions of simulated objects (robot_io.sim.motions): the same numbers as the
formulas they replaced in app/benches/track.py, app/benches/dynamic.py and app/sources.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_io.sim.motions import (
    MOTIONS,
    motion_increments,
    motion_transform,
    occluder_xy,
    slerp_increments,
    smoothstep,
)


def _old_increments(motion: str, steps: int) -> list[np.ndarray]:
    """app.benches.track.motion_increments before the move (with its _rot_z)."""
    u = np.linspace(0.0, 1.0, steps + 1)
    s = 3 * u**2 - 2 * u**3
    ds = np.diff(s)
    translate = {"easy": (0.0, 0.10), "medium": (0.0, 0.0), "hard": (0.0, 0.10)}[motion]
    turn = {"easy": 0.0, "medium": 180.0, "hard": 90.0}[motion]
    out = []
    for d in ds:
        a = math.radians(turn * d)
        T = np.eye(4)
        T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
        T[0, 3], T[1, 3] = translate[0] * d, translate[1] * d
        out.append(T)
    return out


def _old_slerp(T: np.ndarray, steps: int) -> list[np.ndarray]:
    """The increments SimSource.move_object applied before the move."""
    from scipy.spatial.transform import Rotation, Slerp

    T = np.asarray(T, dtype=np.float64)
    ends = Rotation.concatenate([Rotation.identity(), Rotation.from_matrix(T[:3, :3])])
    slerp = Slerp([0.0, 1.0], ends)
    done, out = np.eye(4), []
    for k in range(1, steps + 1):
        a = k / steps
        target = np.eye(4)
        target[:3, :3] = slerp(a).as_matrix()
        target[:3, 3] = a * T[:3, 3]
        inc = np.eye(4)
        inc[:3, :3] = target[:3, :3] @ done[:3, :3].T
        inc[:3, 3] = target[:3, 3] - done[:3, 3]
        out.append(inc)
        done = target
    return out


@pytest.mark.parametrize("motion", MOTIONS)
@pytest.mark.parametrize("steps", [2, 7, 45])
def test_increments_are_the_old_ones_bit_for_bit(motion, steps) -> None:
    new, old = motion_increments(motion, steps), _old_increments(motion, steps)
    assert len(new) == steps
    for a, b in zip(new, old, strict=True):
        assert a.shape == (4, 4) and np.array_equal(a, b)


def test_smoothstep_ends_at_one_and_matches_the_increments() -> None:
    s = smoothstep(45)
    assert s.shape == (45,) and s[-1] == 1.0 and np.all(np.diff(s) > 0)
    u = np.linspace(0.0, 1.0, 46)[1:]
    assert np.array_equal(s, 3 * u**2 - 2 * u**3)
    # The easy motion's shift after k steps is the smoothstep progress times 10 cm.
    y = np.cumsum([T[1, 3] for T in motion_increments("easy", 45)])
    assert np.allclose(y, 0.10 * s, atol=1e-15)


def test_motion_transforms_compose_the_increments() -> None:
    easy = motion_transform("easy")
    assert np.allclose(easy[:3, :3], np.eye(3)) and np.allclose(easy[:3, 3], [0, 0.10, 0])
    med = motion_transform("medium")
    assert np.allclose(med[:3, 3], 0) and np.allclose(med[:2, :2], -np.eye(2), atol=1e-9)
    hard = motion_transform("hard", sign=-1.0)
    assert np.allclose(hard[:3, 3], [0, -0.10, 0])
    assert np.allclose(hard[:2, :2], [[0, -1], [1, 0]], atol=1e-9)  # 90° about +z
    # Composing the increments the way SimWorld.perturb applies them gives the same motion.
    R = np.eye(3)
    for inc in motion_increments("hard", 7):
        R = inc[:3, :3] @ R
    assert np.allclose(R, hard[:3, :3], atol=1e-9)
    # The old composition (app.benches.dynamic.motion_transform), bit for bit.
    R, t = np.eye(3), np.zeros(3)
    for inc in _old_increments("hard", 30):
        R = inc[:3, :3] @ R
        t = t + inc[:3, 3]
    assert np.array_equal(motion_transform("hard", -1.0)[:3, :3], R)
    assert np.array_equal(motion_transform("hard", -1.0)[:3, 3], -1.0 * t)


def test_slerp_increments_are_the_old_ones_and_compose_to_the_motion() -> None:
    T = motion_transform("hard")
    T[0, 3] = 0.03
    for steps in (1, 60):
        new = slerp_increments(T, steps)
        old = _old_slerp(T, steps)
        assert len(new) == steps
        for a, b in zip(new, old, strict=True):
            assert np.array_equal(a, b)
        R, t = np.eye(3), np.zeros(3)
        for inc in new:  # rigid, and composed as perturb does they end at T
            assert np.allclose(inc[:3, :3] @ inc[:3, :3].T, np.eye(3), atol=1e-12)
            assert np.isclose(np.linalg.det(inc[:3, :3]), 1.0)
            R, t = inc[:3, :3] @ R, t + inc[:3, 3]
        assert np.allclose(R, T[:3, :3], atol=1e-9) and np.allclose(t, T[:3, 3], atol=1e-12)


def test_occluder_stands_between_the_camera_and_the_end_position() -> None:
    start = np.array([0.52, -0.08])
    cam = (1.2, 0.6)
    xy = occluder_xy(start, cam)
    end = start + np.array([0.0, 0.10])  # the old place_occluder, inline
    d = (np.array(cam) - end) / np.linalg.norm(np.array(cam) - end)
    assert xy.shape == (2,) and np.array_equal(xy, end + 0.11 * d)
    assert np.isclose(np.linalg.norm(xy - end), 0.11)
