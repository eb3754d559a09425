"""The motion preview: each step's pose by the reach check's IK, the gripper, the clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.motion_preview import (
    TABLE,
    UNLISTED,
    Obstacles,
    PreviewConfig,
    _box_distance,
    motion_preview,
    preview_md,
    preview_words,
    scene_obstacles,
)
from grasp.gripper import gripper_boxes
from robot_io.plans import grasp_plan, home_plan, place_plan
from robot_io.reach import PlanRefusedError, ReachChecker

Q_HOME = np.array([0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, 0.7854])  # franky-sim's start pose
T_WORLD_BASE = np.eye(4)
T_WORLD_BASE[:3, 3] = (-0.1, 0.05, 0.02)  # a base off the world origin exercises the frames


@pytest.fixture(scope="module")
def checker():
    return ReachChecker()


def _down(p_world) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach = world -z
    T[:3, 3] = p_world
    return T


def _grasp(p_world=(0.45, 0.1, 0.08), width_m=0.03):
    return grasp_plan(_down(p_world), width_m, T_WORLD_BASE, target="mug")


def test_the_last_pose_is_the_plans_last_pose(checker):
    plan = _grasp()
    pv = motion_preview(plan, Q_HOME, checker)
    assert len(pv.poses) == len(plan.steps) + 1
    assert [p.label for p in pv.poses] == ["start", *(s.label for s in plan.steps)]
    assert pv.plan_hash == plan.content_hash()
    last_move = plan.moves[-1]
    np.testing.assert_allclose(checker.fk(pv.poses[-1].q_rad), last_move.T_base_ee, atol=2e-3)
    np.testing.assert_allclose(
        pv.poses[-1].T_world_ee, T_WORLD_BASE @ last_move.T_base_ee, atol=2e-3
    )
    # Every move's key pose is where that move ends.
    for p in pv.poses[1:]:
        step = plan.steps[p.step]
        if hasattr(step, "T_base_ee"):
            np.testing.assert_allclose(checker.fk(p.q_rad), step.T_base_ee, atol=2e-3)
    np.testing.assert_allclose(pv.poses[0].q_rad, Q_HOME)
    # The played path ends on the last pose, and each key pose is one of its samples.
    np.testing.assert_allclose(pv.q_path[-1], pv.poses[-1].q_rad)
    for k, p in enumerate(pv.poses):
        np.testing.assert_allclose(pv.q_path[pv.sample_of_pose(k)], p.q_rad)
    assert np.all(np.diff(pv.pose_of_sample) >= 0) and pv.pose_of_sample[-1] == len(pv.poses) - 1


def test_a_joint_move_ends_on_its_joints(checker):
    start = Q_HOME + np.array([0.3, 0.2, 0.0, 0.2, 0.0, 0.0, 0.0])
    plan = home_plan(T_WORLD_BASE @ checker.fk(start), Q_HOME, T_WORLD_BASE)
    pv = motion_preview(plan, start, checker)
    assert pv.poses[-1].op == "joints"
    np.testing.assert_allclose(pv.poses[-1].q_rad, Q_HOME)
    np.testing.assert_allclose(pv.poses[-1].T_world_ee, T_WORLD_BASE @ checker.fk(Q_HOME))


def test_the_gripper_follows_open_and_close(checker):
    plan = place_plan(
        _down((0.45, 0.1, 0.08)), 0.03, (0.45, 0.1, 0.0), (0.45, -0.1, 0.0), T_WORLD_BASE
    )
    pv = motion_preview(plan, Q_HOME, checker, width_start_m=0.0)
    by = {(p.op, p.label): p for p in pv.poses}
    assert pv.poses[0].width_m == 0.0  # as the robot said
    assert by[("open", "open")].width_m == pytest.approx(0.08) and not by[("open", "open")].closed
    close = by[("close", "close")]
    assert close.closed and close.width_m == pytest.approx(0.03)  # stops on the object
    assert by[("move", "lift")].closed and by[("move", "above-place")].closed
    release = by[("open", "release")]
    assert not release.closed and release.width_m == pytest.approx(0.08)
    assert not by[("move", "retreat")].closed
    # Each played sample has the width of the key pose it leads to.
    for k, p in enumerate(pv.poses):
        assert np.all(pv.width_path_m[pv.pose_of_sample == k] == p.width_m)


def test_a_step_near_an_object_is_flagged_and_named(checker):
    plan = _grasp()
    pre = T_WORLD_BASE @ plan.moves[0].T_base_ee  # the pre-grasp pose, 10 cm over the grasp
    # A screwdriver's tip 4 mm beside the palm's +x face at the pre-grasp pose.
    palm_c, palm_h = gripper_boxes()[0]
    p_hand = palm_c + np.array([palm_h[0] + 0.004, 0.0, 0.0])
    tip = (pre @ np.append(p_hand, 1.0))[:3]
    pts = np.array([tip, tip + np.array([0.0, 0.3, 0.0])])  # and a point far beside the path
    obs = scene_obstacles(pts, np.ones(2), [("screwdriver", np.array([0, 1]))])
    pv = motion_preview(plan, Q_HOME, checker, obs)
    flagged = {p.label: p for p in pv.flagged}
    # The palm is 9.2 cm tall: it passes the tip on the 10 cm approach down from the
    # pre-grasp pose and on the lift back up to it; at the grasp it is 5 cm under it.
    assert set(flagged) == {"pre-grasp", "approach", "lift", "hold"}
    assert all(p.nearest == "screwdriver" for p in flagged.values())
    assert flagged["pre-grasp"].clearance_m == pytest.approx(0.004, abs=5e-4)
    close = next(p for p in pv.poses if p.label == "close")
    assert math.isinf(close.clearance_m) and close.nearest == ""
    assert "pre-grasp: 4 mm from screwdriver" in preview_words(pv)
    assert "🔴 **pre-grasp: 4 mm from screwdriver (margin 10 mm)**" in preview_md(pv)
    # The margin is the config's: at 3 mm nothing is flagged.
    loose = motion_preview(plan, Q_HOME, checker, obs, PreviewConfig(margin_m=0.003))
    assert not loose.flagged
    assert preview_words(loose) == "every step keeps 3 mm from the other Gaussians and the table"


def test_a_grasp_low_over_the_table_is_flagged_at_the_table(checker):
    # Fingertips 8.9 mm past the TCP: a grasp 1.2 cm over the top leaves 3 mm.
    plan = _grasp((0.45, 0.1, 0.042))
    table = (0.03, (0.45, 0.0), (1.4, 1.4))
    # A table Gaussian and one of the grasped mug (left out: the hand is meant to touch it).
    pts = np.array([[0.45, 0.3, 0.031], [0.45, 0.1, 0.042]])
    exclude = np.array([False, True])
    obs = scene_obstacles(pts, np.ones(2), exclude=exclude, table=table, config=PreviewConfig())
    assert len(obs.points_world) == 0  # the table Gaussian is stood for by the top
    pv = motion_preview(plan, Q_HOME, checker, obs)
    approach = next(p for p in pv.poses if p.label == "approach")
    assert approach.flagged and approach.nearest == TABLE
    # The top stands 5 mm (table_band_m) over the table: 3 mm is in it.
    assert approach.clearance_m == 0.0
    assert "approach: touches the table" in preview_words(pv)
    high = motion_preview(_grasp((0.45, 0.1, 0.08)), Q_HOME, checker, obs)
    assert not high.flagged


def test_the_cell_search_finds_the_nearest_point(checker):
    """The clearance is the least box distance over every sample, as brute force finds it."""
    plan = _grasp()
    rng = np.random.default_rng(3)
    pts = rng.uniform([0.3, -0.05, 0.0], [0.6, 0.25, 0.3], (3000, 3))
    obs = Obstacles(pts, np.zeros(len(pts), np.int64), (UNLISTED,))
    cfg = PreviewConfig(reach_m=0.2)
    pv = motion_preview(plan, Q_HOME, checker, obs, cfg)
    for k, p in enumerate(pv.poses[1:], start=1):
        boxes = gripper_boxes(cfg.gripper, p.width_m)
        c, h = np.stack([b[0] for b in boxes]), np.stack([b[1] for b in boxes])
        want = math.inf
        samples = np.flatnonzero(pv.pose_of_sample == k)
        for q in pv.q_path[samples]:
            T = T_WORLD_BASE @ checker.fk(q)
            want = min(want, float(_box_distance((pts - T[:3, 3]) @ T[:3, :3], c, h).min()))
        want = want if want <= cfg.reach_m else math.inf  # further: not measured
        assert p.clearance_m == pytest.approx(want, abs=1e-9), p.label
    assert sum(math.isfinite(p.clearance_m) for p in pv.poses) >= 5  # most steps measured


def test_an_unreachable_plan_is_a_clear_error(checker):
    far = grasp_plan(_down((0.78, 0.5, 0.55)), 0.02, np.eye(4))  # a metre from the shoulder
    with pytest.raises(PlanRefusedError, match=r"move 0 \(pre-grasp\).*out of reach"):
        motion_preview(far, Q_HOME, checker)
    with pytest.raises(ValueError, match="q_start must be 7 finite joint angles"):
        motion_preview(_grasp(), Q_HOME[:6], checker)
