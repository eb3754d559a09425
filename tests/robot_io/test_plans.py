"""Plans as value objects: layout of the grasp plan, hashing, round trip, task primitives."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from robot_io.plans import (
    Close,
    Move,
    MoveJoints,
    Open,
    PlanConfig,
    Wait,
    carry_plan,
    drawer_plan,
    grasp_plan,
    home_plan,
    place_plan,
    plan_from_dict,
    push_plan,
    release_plan,
    reset_plan,
)


def _top_down(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach = world -z
    T[:3, 3] = p
    return T


T_WORLD_BASE = np.eye(4)
T_WORLD_BASE[2, 3] = 0.1  # a base 10 cm above the world origin exercises the frame change


def test_grasp_plan_steps_follow_the_approach_axis():
    T = _top_down((0.5, 0.1, 0.15))
    plan = grasp_plan(T, 0.02, T_WORLD_BASE, target="mug")
    kinds = [type(s) for s in plan.steps]
    assert kinds == [Open, Move, Move, Wait, Close, Move, Wait]
    pre, approach, lift = (T_WORLD_BASE @ m.T_base_ee for m in plan.moves)
    np.testing.assert_allclose(pre[:3, 3], T[:3, 3] + [0, 0, 0.10])  # back along -approach
    np.testing.assert_allclose(approach, T)
    np.testing.assert_allclose(lift[:3, 3], T[:3, 3] + [0, 0, 0.10])
    close = plan.steps[4]
    # The default closes fully (the fingers stop where the object blocks them).
    assert close.width_m == 0.0 and close.expected_width_m == 0.02
    narrow = grasp_plan(T, 0.02, T_WORLD_BASE, PlanConfig(close_margin_m=0.005))
    assert narrow.steps[4].width_m == pytest.approx(0.015)
    hold = plan.steps[-1]
    assert hold.hold and hold.duration_s == 3.0
    assert "close" in plan.describe() and "mug" in plan.describe()


def test_pre_grasp_backs_off_along_a_tilted_approach():
    T = _top_down((0.5, 0.0, 0.1))
    c, s = np.cos(0.5), np.sin(0.5)
    T[:3, :3] = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ T[:3, :3]
    plan = grasp_plan(T, 0.02, np.eye(4), replace(PlanConfig(), pre_grasp_m=0.08))
    pre = plan.moves[0].T_base_ee
    np.testing.assert_allclose(pre[:3, 3], T[:3, 3] - 0.08 * T[:3, 2], atol=1e-12)


def test_hash_covers_the_content_and_survives_a_round_trip():
    T = _top_down((0.5, 0.1, 0.15))
    a = grasp_plan(T, 0.02, T_WORLD_BASE, target="mug")
    b = grasp_plan(T, 0.02, T_WORLD_BASE, target="mug")
    assert a.content_hash() == b.content_hash()
    T2 = T.copy()
    T2[0, 3] += 0.001
    assert grasp_plan(T2, 0.02, T_WORLD_BASE, target="mug").content_hash() != a.content_hash()
    assert grasp_plan(T, 0.03, T_WORLD_BASE, target="mug").content_hash() != a.content_hash()
    back = plan_from_dict(a.to_dict())
    assert back.content_hash() == a.content_hash()


def test_place_keeps_the_orientation_and_moves_in_the_plane():
    T = _top_down((0.5, 0.1, 0.05))
    plan = place_plan(T, 0.02, (0.5, 0.1, 0.0), (0.4, -0.2, 0.3), np.eye(4))
    place = next(m for m in plan.moves if m.label == "place")
    np.testing.assert_allclose(place.T_base_ee[:3, :3], T[:3, :3])
    np.testing.assert_allclose(place.T_base_ee[:3, 3], (0.4, -0.2, 0.05 + 0.01))
    assert any(isinstance(s, Open) and s.label == "release" for s in plan.steps)


def test_reset_carries_the_object_back_to_its_home_pose():
    home = np.eye(4)
    home[:3, 3] = (0.5, 0.0, 0.0)
    now = np.eye(4)
    now[:2, :2] = [[0, -1], [1, 0]]  # turned 90° and moved
    now[:3, 3] = (0.45, 0.1, 0.0)
    T_obj_grasp = _top_down((0.06, 0.0, 0.07))
    plan = reset_plan(now @ T_obj_grasp, 0.02, now, home, np.eye(4), target="mug")
    place = next(m for m in plan.moves if m.label == "place")
    expect = home @ T_obj_grasp
    np.testing.assert_allclose(place.T_base_ee[:3, :3], expect[:3, :3], atol=1e-12)
    np.testing.assert_allclose(place.T_base_ee[:3, 3], expect[:3, 3] + [0, 0, 0.01], atol=1e-12)


def test_drawer_pulls_along_the_handle_normal():
    T = _top_down((0.55, -0.4, 0.1))
    plan = drawer_plan(T, 0.012, (1.0, 0.0, 0.0), 0.12, np.eye(4))
    pull = next(m for m in plan.moves if m.label == "pull")
    np.testing.assert_allclose(pull.T_base_ee[:3, 3], T[:3, 3] + [0.12, 0, 0])
    push = drawer_plan(T, 0.012, (2.0, 0.0, 0.0), -0.05, np.eye(4))
    assert any(m.label == "push" for m in push.moves)


Q_HOME = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])


def test_the_task_plans_after_a_grasp_release_carry_and_go_home():
    T = _top_down((0.5, 0.1, 0.15))
    release = release_plan(T, T_WORLD_BASE, target="mug")
    assert [type(s) for s in release.steps] == [Open, Move] and release.kind == "release"
    back = T_WORLD_BASE @ release.moves[0].T_base_ee
    np.testing.assert_allclose(back[:3, 3], T[:3, 3] + [0, 0, 0.10])  # -approach is up
    carry = carry_plan(_top_down((0.4, 0.2, 0.05)), T_WORLD_BASE, kind="reset", meta={"a": 1})
    assert [s.label for s in carry.steps] == [
        "above-place",
        "place",
        "settle",
        "release",
        "retreat",
    ]
    assert carry.kind == "reset" and carry.meta == {"a": 1}
    low = home_plan(_top_down((0.5, 0.1, 0.05)), Q_HOME, T_WORLD_BASE)
    assert [type(s) for s in low.steps] == [Move, MoveJoints]
    assert low.moves[0].T_base_ee[2, 3] == pytest.approx(0.25)  # rises first, straight up
    high = home_plan(_top_down((0.5, 0.1, 0.5)), Q_HOME, T_WORLD_BASE)
    assert [type(s) for s in high.steps] == [MoveJoints]
    again = plan_from_dict(low.to_dict())
    assert again.content_hash() == low.content_hash()
    np.testing.assert_allclose(again.steps[-1].q_rad, Q_HOME, atol=1e-6)
    assert "joints home" in low.describe()
    with pytest.raises(ValueError, match="q_home_rad must be 7 finite joint angles"):
        home_plan(T, Q_HOME[:6], T_WORLD_BASE)


def test_a_joint_move_is_reach_checked_along_its_way():
    from robot_io.reach import PlanRefusedError, ReachChecker

    checker = ReachChecker()
    start = Q_HOME + np.array([0.3, 0.2, 0.0, 0.2, 0.0, 0.0, 0.0])
    plan = home_plan(checker.fk(start), Q_HOME, np.eye(4))
    report = checker.check_plan(plan, start)
    np.testing.assert_allclose(report.q_path[-1], Q_HOME)
    past = Q_HOME.copy()
    past[3] = 0.5  # joint 4 bends the other way: past its limit
    bad = home_plan(checker.fk(start), past, np.eye(4))
    with pytest.raises(PlanRefusedError, match=r"sets joint 4 to \+0\.500 rad, outside"):
        checker.check_plan(bad, start)


def test_closing_a_drawer_pushes_its_handle_with_the_fingers_shut():
    T = _top_down((0.55, -0.4, 0.1))
    plan = push_plan(T, (-2.0, 0.0, 0.0), 0.10, np.eye(4), target="drawer")
    labels = ["shut fingers", "pre-push", "push", "settle", "let go", "retreat"]
    assert [s.label for s in plan.steps] == labels  # held at the push's end, opened, back
    assert plan.steps[0].width_m == 0.0 and plan.meta["distance_m"] == -0.10
    assert plan.steps[4].width_m == PlanConfig().open_width_m  # no bar pinched on the way
    front, push, back = (m.T_base_ee[:3, 3] for m in plan.moves)
    np.testing.assert_allclose(front, T[:3, 3] + [-0.15, 0, 0])  # in front of the open handle
    np.testing.assert_allclose(push, T[:3, 3] + [-0.015, 0, 0])  # short of the closed one
    np.testing.assert_allclose(back - push, [-0.10, 0, 0], atol=1e-12)
    # Where the planner knows the handle's face: to a stop it names (here 4 mm out).
    to_stop = push_plan(T, (-1.0, 0.0, 0.0), 0.10, np.eye(4), stop_m=0.004)
    np.testing.assert_allclose(to_stop.moves[1].T_base_ee[:3, 3], T[:3, 3] + [-0.004, 0, 0])
    assert to_stop.meta["stop_m"] == 0.004
    with pytest.raises(ValueError, match="opening_m=0 must be > 0"):
        push_plan(T, (1.0, 0.0, 0.0), 0, np.eye(4))
    with pytest.raises(ValueError, match="stop_m=nan must be finite"):
        push_plan(T, (1.0, 0.0, 0.0), 0.1, np.eye(4), stop_m=float("nan"))


def test_bad_input_says_what_is_wrong():
    with pytest.raises(ValueError, match="T_world_grasp"):
        grasp_plan(np.ones((4, 4)), 0.02, np.eye(4))
    with pytest.raises(ValueError, match="width_m"):
        grasp_plan(_top_down((0.5, 0, 0.1)), 0.2, np.eye(4))
    with pytest.raises(ValueError, match="n_world"):
        drawer_plan(_top_down((0.5, 0, 0.1)), 0.01, (0, 0, 0), 0.1, np.eye(4))
    with pytest.raises(ValueError, match="approach_dynamics"):
        PlanConfig(approach_dynamics=0)
    with pytest.raises(ValueError, match="missing the field"):
        plan_from_dict({"kind": "grasp"})


def test_a_pose_read_back_from_a_plan_file_reaches_the_arm_as_a_rotation():
    """Plans store poses to 1e-6; this pre-grasp pose of an approved CLI plan (written and
    read back) is orthonormal only to 9.5e-7, which the driver refused at 1e-6. It takes it
    now and hands the arm the nearest exact rotation."""
    from types import SimpleNamespace

    from robot_io.franky_robot import FrankyRobot
    from robot_io.geometry import is_rigid

    T = np.array(
        [
            [-0.07096, 0.996744, -0.038278, 0.506708],
            [0.997416, 0.070473, -0.013926, 0.057138],
            [-0.011183, -0.039167, -0.99917, 0.166279],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    assert not is_rigid(T, atol=1e-6)
    robot = object.__new__(FrankyRobot)  # no connection: only the pose check runs
    robot._franky = SimpleNamespace(Affine=lambda M: M)
    sent = robot._affine(T)
    R = sent[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0 and np.abs(sent - T).max() < 2e-6
    with pytest.raises(ValueError, match="not a rigid"):
        robot._affine(np.diag([1.0, 1.0, 1.1, 1.0]))
