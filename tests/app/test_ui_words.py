"""The page's words for operators (app.operator_words): no program names in a failure, a
plan's goal, length and duration computed from the plan itself."""

from __future__ import annotations

import numpy as np
import pytest

from app.operator_words import (
    about_s,
    count_words,
    plan_duration_s,
    plan_goal,
    plan_headline,
    plan_steps_md,
    reason_words,
)
from robot_io.plans import Close, Move, Open, Plan, Wait


def _at(z_m: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, z_m)
    return T


def _pick(part: str = "handle") -> Plan:
    steps = (
        Open("open", 0.08),
        Move("pre-grasp", _at(0.3), 1.0),
        Move("approach", _at(0.2), 0.5),
        Close("grasp", 0.03, 40.0, 0.035),
        Wait("hold", 3.0, hold=True),
    )
    meta = {"query": {"object": "mug", "part": part}}
    return Plan("grasp", "mug", steps, np.eye(4), meta)


def test_failures_lose_the_programs_names() -> None:
    msg = "select_proposal failed: VerbRefusedError: select_proposal: no proposal 4; propose"
    assert reason_words("select_proposal", msg) == "no proposal 4; propose"
    assert reason_words("build", "build failed: RuntimeError: out of memory") == "out of memory"
    assert reason_words("query", "query: below the floor") == "below the floor"


def test_a_plans_goal_and_duration_come_from_the_plan() -> None:
    plan = _pick()
    assert plan_goal(plan) == "pick the mug by its handle"
    assert plan_goal(_pick(part="")) == "pick the mug"
    # From the pre-grasp: 0.1 m down at 0.15 x 0.5 of 3 m/s, 9 m/s² (0.444 s cruising and
    # 0.333 s speeding up and down), the fingers 50 mm at 50 mm/s, and the 3 s hold.
    assert plan_duration_s(plan) == pytest.approx(0.1 / 0.225 + 0.225 / 0.675 + 1.0 + 3.0)
    # From a hand 0.2 m above the pre-grasp, at full dynamics: that move is added.
    slow = plan_duration_s(plan, T_base_ee_start=_at(0.5))
    assert slow == pytest.approx(plan_duration_s(plan) + 0.2 / 0.45 + 0.45 / 1.35)
    assert plan_headline(plan, 4.78) == "Plan ready: pick the mug by its handle, 5 steps, about 5 s"
    assert about_s(0.4) == "under 1 s" and about_s(150.0) == "about 2 min"


def test_the_steps_wrap_and_the_counts_say_what_is_shown() -> None:
    md = plan_steps_md(_pick())
    assert "```" not in md and md.count("\n") == 4
    assert "2. move to **pre-grasp**: x +0.500, y +0.000, z +0.300 m" in md
    assert count_words(28, 28, "grasps") == "28 grasps"
    assert count_words(10, 28, "grasps") == "the top 10 of 28 grasps"


def test_a_clicked_proposal_is_named_as_the_page_shows_it() -> None:
    plan = _pick(part="")
    meta = {"query": {"object": "proposal 4", "part": ""}}
    assert plan_goal(Plan("grasp", "", plan.steps, np.eye(4), meta)) == "pick object proposal 5"
    assert plan_goal(Plan("grasp", "mug", plan.steps, np.eye(4), meta)) == "pick the mug"
