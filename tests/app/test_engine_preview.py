"""The engine previews every plan it shows: from the arm's joints when it planned, the
grasped object's Gaussians left out, the others named by the scene's object list. On the
fake arm and tabletop of test_engine_tasks (no simulator)."""

from __future__ import annotations

import math

from app.engine import Engine
from grasp import GraspResult
from splat.scene_objects import listed
from tests.app.test_engine import FakeSource
from tests.app.test_engine_chains import chain_engine
from tests.app.test_engine_tasks import MUG_XY, _top_down_grasp


def test_the_grasped_object_is_left_out_and_the_others_are_named():
    eng = chain_engine()
    try:
        s = eng.scene
        s.objects = listed(s.objects, eng.mug_idx, "mug", s.means)  # "mug-1"
        eng.grasps = GraspResult([_top_down_grasp(MUG_XY)])  # across the mug, the palm on its rim
        prepared = eng.plan_grasp(0)
        pv = prepared.preview
        assert prepared.preview_note == "" and pv.plan_hash == prepared.plan_hash
        assert not pv.flagged  # the fingers close on the mug: it is no obstacle
        assert 0 < pv.seconds < 5.0  # measured by the engine (its bound is a benchmark's)
        # The same plan with the mug not known as its target: the hand comes onto it.
        mug = eng._obstacles(prepared.plan)
        assert "mug-1" in mug.names and not any(mug.names[g] == "mug-1" for g in mug.group)
        eng.query_result = None
        seen = eng._preview(prepared.plan)[0]
        near = {p.label: p for p in seen.flagged}
        assert {"approach", "close"} <= set(near)
        assert near["close"].nearest == "mug-1" and near["close"].clearance_m == 0.0
        assert math.isinf(seen.poses[0].clearance_m)  # the start, high over the table
    finally:
        eng.close()


def test_without_a_robot_the_plan_says_why_it_has_no_preview():
    eng = chain_engine()
    try:
        plan = eng.plan_grasp(0).plan
    finally:
        eng.close()
    bare = Engine(FakeSource(robot=None))
    try:
        assert bare._preview(plan) == (None, "no robot: nothing to preview")
    finally:
        bare.close()
