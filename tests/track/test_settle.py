"""Settling after a move: the constant-velocity prediction, and the search over turns about
the vertical that finds a uniformly coloured mug's handle after a turn the tracking missed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_io.frame import Frame
from robot_io.geometry import look_at, project_points
from tests.track.test_icp import _box_surface
from track.config import SettleConfig, TrackConfig
from track.rigid import extrapolate_motion, pose_error, transform
from track.settle import pose_score, search_yaw

W, H = 160, 120
K = np.array([[170.0, 0, (W - 1) / 2], [0, 170.0, (H - 1) / 2], [0, 0, 1]])
AXIS = np.array([0.5, 0.0, 0.0])  # the mug stands here on the table (z = 0)
CFG = TrackConfig()


def _turn(deg: float, about: np.ndarray = AXIS, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    a = math.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[:3, 3] = about - T[:3, :3] @ about + np.asarray(shift)
    return T


def _errors_at_mug(T: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(translation error at the mug's axis [m], rotation error [deg]) of a pose [4,4].

    The translation is compared where the mug stands, not at the world origin 0.5 m away,
    where a turn off by 1.7° reads as 13 mm while the mug's points are within 3 mm."""
    t_err = float(np.linalg.norm(transform(T, AXIS[None])[0] - transform(T_true, AXIS[None])[0]))
    return t_err, pose_error(T, T_true)[1]


def _mug(handle: bool = True, step: float = 0.002) -> np.ndarray:  # [M,3] its surface
    """An 8 cm wide, 9 cm tall cylinder with a closed top and, on its +x side, a handle (a
    half ring of 8 mm tube reaching 3.8 cm out: about a seventh of the surface points)."""
    r, h = 0.04, 0.09
    a = np.arange(0, 2 * np.pi, step / r)
    z = np.arange(0.0, h, step)
    aa, zz = np.meshgrid(a, z, indexing="ij")
    wall = np.stack([r * np.cos(aa).ravel(), r * np.sin(aa).ravel(), zz.ravel()], 1)
    g = np.arange(-r, r + 1e-9, step)
    x, y = np.meshgrid(g, g, indexing="ij")
    inside = x**2 + y**2 <= r**2
    top = np.stack([x[inside], y[inside], np.full(inside.sum(), h)], 1)
    parts = [wall, top]
    if handle:
        t = np.arange(-np.pi / 2, np.pi / 2, step / 0.03)
        s = np.arange(0, 2 * np.pi, step / 0.008)
        tt, ss = np.meshgrid(t, s, indexing="ij")
        R = 0.03 + 0.008 * np.cos(ss)
        ring = np.stack(
            [
                r + R.ravel() * np.cos(tt).ravel(),
                0.008 * np.sin(ss).ravel(),
                0.045 + R.ravel() * np.sin(tt).ravel(),
            ],
            1,
        )
        parts.append(ring)
    return np.concatenate(parts) + AXIS


def _table(step: float = 0.003) -> np.ndarray:
    g = np.arange(-0.15, 0.15 + 1e-9, step)
    x, y = np.meshgrid(g, g, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1) + AXIS * [1, 1, 0]


def _frame(points: np.ndarray, T_world_cam: np.ndarray) -> Frame:
    """Nearest-point depth of a dense cloud, a stand-in for the sensor."""
    import cv2

    u, v, z, ok = project_points(points, K, T_world_cam, W, H)
    d = np.full(H * W, np.inf)
    np.minimum.at(d, v[ok] * W + u[ok], z[ok])
    d = np.where(np.isfinite(d), d, 0).reshape(H, W).astype(np.float32)
    d = np.where(d > 0, d, cv2.dilate(d, np.ones((3, 3), np.uint8)))
    return Frame(np.zeros((H, W, 3), np.uint8), d, K, T_world_cam)


def _cameras() -> list[np.ndarray]:
    target = AXIS + np.array([0, 0, 0.04])
    return [
        look_at(np.array([0.15, 0.05, 0.35]), target),
        look_at(np.array([0.5, -0.4, 0.3]), target),
    ]


def _views(model: np.ndarray, T_true: np.ndarray) -> list[Frame]:
    world = np.concatenate([_table(), transform(T_true, model)])
    return [_frame(world, T) for T in _cameras()]


def test_extrapolation_carries_the_last_step_on_about_the_centre():
    centre = np.array([0.4, 0.1, 0.05])
    T_prev = np.eye(4)
    T_last = _turn(10.0, centre, (0.01, 0.0, 0.0))
    T_next = extrapolate_motion(T_prev, T_last, transform(T_last, centre[None])[0], 1.0)
    # Two steps: 20° about the (moving) centre, which went 2 cm.
    _, deg = pose_error(T_next, _turn(20.0))
    assert abs(deg) < 1e-6
    np.testing.assert_allclose(
        transform(T_next, centre[None])[0], centre + np.array([0.02, 0, 0]), atol=1e-9
    )
    half = extrapolate_motion(T_prev, T_last, transform(T_last, centre[None])[0], 0.5)
    np.testing.assert_allclose(
        transform(half, centre[None])[0], centre + np.array([0.015, 0, 0]), atol=1e-9
    )
    np.testing.assert_allclose(extrapolate_motion(T_prev, T_last, centre, 0.0), T_last, atol=1e-12)


@pytest.mark.parametrize("turn_deg", [150.0, -100.0])
def test_search_finds_the_handle_after_a_turn_the_tracking_missed(turn_deg):
    model = _mug()
    T_true = _turn(turn_deg)
    frames = _views(model, T_true)
    found = search_yaw(model, np.eye(4), frames, CFG)
    assert found.accepted, found.reason
    t_err, r_err = _errors_at_mug(found.T, T_true)
    assert r_err < 8.0 and t_err < 0.01, (r_err, t_err)
    assert found.score > found.score_now + CFG.settle.min_gain
    live = _live(model, frames)
    assert (
        pose_score(model, found.T, frames, live, CFG)[0]
        > pose_score(model, np.eye(4), frames, live, CFG)[0]
    )


def _live(model, frames):
    from track.settle import live_region

    return live_region(model, frames, CFG)


def test_search_leaves_a_right_pose_and_a_symmetric_object_alone():
    model = _mug()
    found = search_yaw(model, np.eye(4), _views(model, np.eye(4)), CFG)
    assert not found.accepted and found.reason
    np.testing.assert_array_equal(found.T, np.eye(4))
    # Without a handle no turn is told from another: nothing is applied.
    plain = _mug(handle=False)
    found = search_yaw(plain, np.eye(4), _views(plain, _turn(150.0)), CFG)
    assert not found.accepted and found.reason
    np.testing.assert_array_equal(found.T, np.eye(4))
    # Nothing to see: a clear answer, not a crash.
    empty = [Frame(np.zeros((H, W, 3), np.uint8), np.zeros((H, W), np.float32), K, _cameras()[0])]
    found = search_yaw(model, np.eye(4), empty, CFG)
    assert not found.accepted and "too few" in found.reason


def test_a_turn_that_leaves_a_symmetric_object_the_same_is_refused():
    """With the score's margin switched off, a block's best other turn (a quarter or half
    turn, which looks the same) is still refused: its surface coincides with the current
    one. The mug's handle, turned, does not."""
    from dataclasses import replace

    lax = replace(CFG, settle=replace(CFG.settle, min_gain=-2.0))
    block = _box_surface(0.002)  # 6x6x5 cm, standing at AXIS
    found = search_yaw(block, np.eye(4), _views(block, _turn(3.0)), lax)
    assert not found.accepted and "looks the same" in found.reason, found.reason
    mug = _mug()
    found = search_yaw(mug, np.eye(4), _views(mug, _turn(150.0)), lax)
    assert found.accepted, found.reason


def test_config_rejects_bad_settle_values():
    with pytest.raises(ValueError, match=r"SettleConfig: .*yaw_steps=1"):
        TrackConfig(settle=SettleConfig(yaw_steps=1))


def _gaussian_scene():
    """The mug (uniformly coloured: nothing for the 2-D tracker) as 3 mm Gaussians on a
    grey table; the mask selects the mug."""
    import torch

    from splat.scene import GaussianScene

    mug, table = _mug(step=0.003), _table(0.004)
    means = torch.as_tensor(np.concatenate([mug, table]), dtype=torch.float32)
    n = len(means)
    colors = torch.cat(
        [torch.tensor([[0.8, 0.2, 0.2]]).expand(len(mug), 3), torch.full((len(table), 3), 0.5)]
    )
    scene = GaussianScene(
        means,
        log_scales=torch.full((n, 3), math.log(0.0025)),
        opacity_logits=torch.full((n,), 4.0),
        colors=colors,
    )
    mask = torch.zeros(n, dtype=torch.bool)
    mask[: len(mug)] = True
    return scene, mask


def _rendered(world, turned_deg: float, mask, stamp: float) -> list[Frame]:
    """What the two cameras see with the mug of ``world`` turned by ``turned_deg``."""
    import torch

    from tests.track.test_object_tracker import _render

    truth = world.clone()
    truth.apply_rigid(torch.as_tensor(_turn(turned_deg), dtype=torch.float32), mask)
    return [
        _render(truth, T, f"cam{k}", K=K, W=W, H=H, stamp=stamp) for k, T in enumerate(_cameras())
    ]


def test_tracker_settle_turns_the_gaussians_to_the_handle():
    """``ObjectTracker.settle``: the mug was turned by 150° while nothing was tracked; the
    search turns its Gaussians (and only its) to where the cameras see the handle."""
    from dataclasses import replace

    import torch

    from track.object_tracker import ObjectTracker

    scene, mask = _gaussian_scene()
    world = scene.clone()  # the real mug, rendered as the cameras would see it
    table_before = scene.means[~mask].clone()
    cfg = replace(CFG, max_cameras=0, mask_scale=1.0, lk_levels=1)
    tracker = ObjectTracker(scene, mask, cfg)
    tracker.start(_rendered(world, 0.0, mask, stamp=0.0))
    found = tracker.settle(_rendered(world, 150.0, mask, stamp=1.0))
    assert found is not None and found.accepted, found and found.reason
    t_err, r_err = _errors_at_mug(tracker.T_total, _turn(150.0))
    assert r_err < 8.0 and t_err < 0.01, (r_err, t_err)
    truth = scene.clone()
    truth.means[mask] = torch.as_tensor(
        transform(_turn(150.0), _mug(step=0.003)), dtype=torch.float32
    )
    assert float((scene.means[mask] - truth.means[mask]).norm(dim=1).median()) < 0.01
    assert torch.equal(scene.means[~mask], table_before)
    # Asked again at the same pose, nothing more is turned.
    again = tracker.settle(_rendered(world, 150.0, mask, stamp=2.0))
    assert not again.accepted
