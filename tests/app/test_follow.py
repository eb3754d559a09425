"""The scene follows the hand (app.follow): held Gaussians ride with the hand's measured pose,
a drawer's only along its slide, and a let-go object falls to where it rests."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from app.follow import FollowConfig, HandRider, PlanFollower, fall_to_rest, hand_motion
from robot_io.plans import Close, Move, Open
from splat.scene import GaussianScene


def _pose(xyz, yaw_deg=0.0) -> np.ndarray:
    a = np.deg2rad(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = xyz
    return T


def _scene(n=40, seed=0):
    rng = np.random.default_rng(seed)
    means = torch.as_tensor(rng.uniform(-0.05, 0.05, (n, 3)) + np.array([0.5, 0.1, 0.05]))
    scene = GaussianScene(means.float())
    mask = torch.zeros(n, dtype=torch.bool)
    mask[: n // 2] = True
    return scene, mask


class Hand:
    """A hand pose that the test moves (thread-safe reads)."""

    def __init__(self, T):
        self.T, self._lock = np.asarray(T, dtype=np.float64), threading.Lock()

    def __call__(self):
        with self._lock:
            return self.T.copy()

    def set(self, T):
        with self._lock:
            self.T = np.asarray(T, dtype=np.float64)


def test_hand_motion_is_the_hands_own_or_its_slide():
    T0, T1 = _pose((0.5, 0.1, 0.1)), _pose((0.6, 0.0, 0.3), 30.0)
    M = hand_motion(T0, T1)
    np.testing.assert_allclose(M @ T0, T1, atol=1e-12)
    slide = hand_motion(T0, T1, axis=np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(slide, _pose((0.1, 0.0, 0.0)), atol=1e-12)


def test_held_gaussians_follow_the_measured_hand_and_the_rest_stay():
    scene, mask = _scene()
    before = scene.means.clone()
    hand = Hand(_pose((0.5, 0.1, 0.12)))
    moves = []
    rider = HandRider(scene, mask, hand, rate_hz=200.0, on_move=moves.append).start()
    T_end = _pose((0.35, -0.1, 0.22), 45.0)
    for k in range(1, 6):  # a motion in steps, read by the thread as it goes
        a = k / 5
        hand.set(_pose((0.5 - 0.15 * a, 0.1 - 0.2 * a, 0.12 + 0.1 * a), 45.0 * a))
        threading.Event().wait(0.02)
    hand.set(T_end)
    T = rider.stop()
    M = T_end @ np.linalg.inv(_pose((0.5, 0.1, 0.12)))
    np.testing.assert_allclose(T, M, atol=1e-9)
    expect = before[mask].double() @ torch.as_tensor(M[:3, :3]).T + torch.as_tensor(M[:3, 3])
    torch.testing.assert_close(scene.means[mask].double(), expect, atol=1e-5, rtol=0)
    assert torch.equal(scene.means[~mask], before[~mask])
    assert len(moves) >= 2 and rider.error is None  # the view saw the motion, not just its end


def test_a_drawer_slides_along_its_axis_only():
    scene, mask = _scene()
    before = scene.means.clone()
    n = np.array([0.0, -1.0, 0.0])
    hand = Hand(_pose((0.5, 0.1, 0.1)))
    rider = HandRider(scene, mask, hand, axis=n, rate_hz=50.0)
    hand.set(_pose((0.51, -0.02, 0.13), 10.0))  # pulled 12 cm, with some wobble
    rider.stop()
    d = (scene.means[mask] - before[mask]).double()
    torch.testing.assert_close(
        d, torch.tensor([[0.0, -0.12, 0.0]], dtype=torch.float64).expand_as(d), atol=1e-6, rtol=0
    )


def test_a_rebuilt_scene_is_not_moved_and_the_reason_is_kept():
    scene, mask = _scene()
    hand = Hand(_pose((0.5, 0.1, 0.1)))
    rider = HandRider(scene, mask[:-1], hand)
    hand.set(_pose((0.5, 0.1, 0.2)))
    before = scene.means.clone()
    rider.stop()
    assert "the scene changed" in rider.error and torch.equal(scene.means, before)


def test_plan_follower_rides_from_close_to_open():
    scene, mask = _scene()
    hand = Hand(_pose((0.5, 0.1, 0.05)))
    started = []

    def at_close():
        started.append(True)
        return HandRider(scene, mask, hand)

    f = PlanFollower(at_close)
    f.on_step(0, Move("approach", np.eye(4)))
    assert f.T_closed is None
    f.on_step(1, Close("close", 0.0, 70.0, 0.05))
    hand.set(_pose((0.4, 0.1, 0.15)))
    # the hand's measured pose when it closed, not where it went on: a place carries from it
    np.testing.assert_allclose(f.T_closed, _pose((0.5, 0.1, 0.05)), atol=1e-12)
    f.on_step(2, Open("release", 0.08))
    f.stop()
    assert started == [True] and f.rode and f.moved and f.T_held is None
    mask_out, T = f.released
    assert mask_out is mask
    np.testing.assert_allclose(T[:3, 3], (-0.1, 0.0, 0.1), atol=1e-9)


def test_a_held_object_rides_on_from_where_it_had_ridden():
    scene, mask = _scene()
    hand = Hand(_pose((0.5, 0.1, 0.15)))
    before = _pose((0.0, 0.0, 0.1))  # the grasp plan lifted it 10 cm
    f = PlanFollower(lambda: None, HandRider(scene, mask, hand), before)
    hand.set(_pose((0.3, 0.1, 0.15)))
    f.stop()
    np.testing.assert_allclose(f.T_held[:3, 3], (-0.2, 0.0, 0.1), atol=1e-9)


def test_a_let_go_object_falls_straight_down_to_where_it_rests():
    lifted = _pose((0.0, 0.0, 0.1))
    c = np.array([0.5, 0.1, 0.15])  # its centre now, 10 cm above where it stood
    np.testing.assert_allclose(fall_to_rest(c, lifted), _pose((0, 0, -0.1)), atol=1e-12)
    # A place released 1 cm above the planned rest: it falls 1 cm.
    placed = _pose((-0.1, 0.1, 0.01))
    planned = _pose((-0.1, 0.1, 0.0))
    F = fall_to_rest(np.array([0.4, 0.2, 0.06]), placed, planned)
    np.testing.assert_allclose(F, _pose((0, 0, -0.01)), atol=1e-12)
    # Never up: a hand that pressed it down leaves it there.
    assert fall_to_rest(c, _pose((0, 0, -0.01)))[2, 3] == 0.0


def test_follow_config_rejects_a_rate_that_is_not_positive():
    with pytest.raises(ValueError, match="ride_rate_hz must be > 0"):
        FollowConfig(ride_rate_hz=0.0)
