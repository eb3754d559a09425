"""The approval gate: only the exact plan, only in the scene it was approved in."""

from __future__ import annotations

import numpy as np
import pytest

from robot_io.approval import ApprovalError, ApprovalGate
from robot_io.plans import grasp_plan


def _plan(x: float = 0.5):
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x, 0.0, 0.1)
    return grasp_plan(T, 0.02, np.eye(4), target="mug")


def test_an_issued_token_approves_that_plan():
    gate = ApprovalGate()
    plan = _plan()
    a = gate.issue(plan)
    assert gate.check(plan, a.token).plan_hash == plan.content_hash()
    assert gate.check(plan, a.token.upper()).token == a.token  # typed in capitals


def test_no_token_or_another_plans_token_is_refused():
    gate = ApprovalGate()
    plan, other = _plan(0.5), _plan(0.51)
    with pytest.raises(ApprovalError, match="not approved"):
        gate.check(plan, None)
    token = gate.issue(other).token
    with pytest.raises(ApprovalError, match="different plan"):
        gate.check(plan, token)
    with pytest.raises(ApprovalError, match="does not approve"):
        gate.check(plan, "0123456789ab")


def test_a_scene_change_makes_approvals_stale():
    gate = ApprovalGate(scene_version=3)
    plan = _plan()
    token = gate.issue(plan).token
    assert gate.scene_changed() == "4"
    with pytest.raises(ApprovalError, match=r"stale.*version 3.*version 4"):
        gate.check(plan, token)
    assert gate.check(plan, gate.issue(plan).token)  # approving again works


def test_a_fixed_secret_lets_a_later_process_check_the_token():
    plan = _plan()
    token = ApprovalGate("scene-a", secret=b"k").issue(plan).token
    assert ApprovalGate("scene-a", secret=b"k").check(plan, token)
    with pytest.raises(ApprovalError, match="scene version scene-b"):
        ApprovalGate("scene-b", secret=b"k").check(plan, token)
    with pytest.raises(ApprovalError):
        ApprovalGate("scene-a").check(plan, token)  # a random secret does not know it


def test_approvals_can_expire():
    now = [100.0]
    gate = ApprovalGate(max_age_s=60, clock=lambda: now[0])
    plan = _plan()
    token = gate.issue(plan).token
    now[0] = 150.0
    assert gate.check(plan, token)
    now[0] = 161.0
    with pytest.raises(ApprovalError, match="expired"):
        gate.check(plan, token)
