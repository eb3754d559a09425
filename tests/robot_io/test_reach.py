"""Workspace, joint limits and reachability on the FR3 model, before anything moves."""

from __future__ import annotations

import numpy as np
import pytest

from robot_io.plans import grasp_plan
from robot_io.reach import PlanRefusedError, ReachChecker

Q_HOME = np.array([0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, 0.7854])  # franky-sim's start pose


@pytest.fixture(scope="module")
def reach():
    return ReachChecker()


def _down(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = p
    return T


def test_forward_kinematics_matches_franky_sim_home(reach):
    # franky reports this EE pose for the FR3 at its home joints (measured in franky-sim).
    np.testing.assert_allclose(reach.fk(Q_HOME)[:3, 3], (0.5544, 0.0, 0.5214), atol=5e-4)
    np.testing.assert_allclose(reach.fk(Q_HOME)[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-3)


def test_ik_reaches_a_table_pose_within_the_limits(reach):
    T = _down((0.5, 0.1, 0.05))
    q = reach.ik(T, Q_HOME)
    assert q is not None
    np.testing.assert_allclose(reach.fk(q), T, atol=1e-3)
    assert np.all(q > reach.lower) and np.all(q < reach.upper)


def test_a_reachable_plan_passes(reach):
    plan = grasp_plan(_down((0.5, 0.1, 0.05)), 0.02, np.eye(4))
    report = reach.check_plan(plan, Q_HOME)
    assert report.samples > 10 and report.min_margin_rad > 0.05
    # Where each move ends on the path: the last sample is the last move's end.
    ends = report.motion_ends
    assert len(ends) == len(plan.moves) and ends[-1] == report.samples - 1
    for i, m in zip(ends, plan.moves, strict=True):
        np.testing.assert_allclose(reach.fk(report.q_path[i]), m.T_base_ee, atol=2e-3)


def test_a_plan_out_of_the_workspace_is_refused_with_where(reach):
    plan = grasp_plan(_down((0.95, 0.0, 0.05)), 0.02, np.eye(4), target="mug")
    with pytest.raises(PlanRefusedError, match=r"pre-grasp.*outside the workspace box"):
        reach.check_plan(plan, Q_HOME)
    below = grasp_plan(_down((0.5, 0.0, -0.05)), 0.02, np.eye(4))
    with pytest.raises(PlanRefusedError, match=r"approach.*outside the workspace"):
        reach.check_plan(below, Q_HOME)


def test_an_unreachable_plan_is_refused(reach):
    # Inside the box but a metre from the shoulder: beyond the FR3's ~0.85 m reach.
    plan = grasp_plan(_down((0.78, 0.5, 0.55)), 0.02, np.eye(4))
    with pytest.raises(PlanRefusedError, match="out of reach"):
        reach.check_plan(plan, Q_HOME)


def test_bad_start_joints_are_an_input_error(reach):
    with pytest.raises(ValueError, match="q_start"):
        reach.check_plan(grasp_plan(_down((0.5, 0, 0.1)), 0.02, np.eye(4)), np.zeros(6))
