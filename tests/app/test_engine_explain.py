"""The engine's empty results say why: the query's stage and suggestion reach the grasp
proposal, unreachable grasps are counted by reason, and a stale plan says what changed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import splat.query
from app.engine import VerbRefusedError
from grasp import Grasp, GraspResult
from tests.app.test_engine import _engine
from tests.splat.test_query_empty import weak_mug_scene

HOME_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])  # the FR3's ready pose


def _top_down(p_world) -> Grasp:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach (z) straight down
    T[:3, 3] = p_world
    return Grasp(T, 0.03, 0.9, np.zeros((2, 3)))


def test_an_empty_query_passes_its_stage_and_suggestion_to_the_proposal(monkeypatch) -> None:
    scene, enc = weak_mug_scene(np.linspace(0.40, 0.60, 40))
    monkeypatch.setattr(splat.query, "scene_text_encoder", lambda _scene: enc)
    with _engine() as eng:
        eng.scene = scene
        qr = eng._do_query("mug")
        s = qr.summary()
        assert s["stage"] == "similarity floor" and s["suggestion"]["suggested"] == 0.55
        res = eng._do_propose_grasps()
        assert not res.grasps and res.stage == "query: similarity floor"
        assert res.suggestion.setting == "QueryConfig.min_similarity"
        assert res.reason.startswith("query: object 'mug': nothing in the scene resembles")
        assert res.to_dict()["suggestion"]["keeps"] == 10


def test_unreachable_grasps_are_counted_by_reason() -> None:
    from robot_io.reach import ReachChecker

    reach = ReachChecker()
    robot = SimpleNamespace(state=lambda: SimpleNamespace(q=HOME_Q, T_base_ee=reach.fk(HOME_Q)))
    with _engine(robot=robot) as eng:
        eng._executor_for = lambda _robot: SimpleNamespace(reach=reach)
        far = GraspResult([_top_down([1.6, 0.0, 0.2]), _top_down([0.0, 1.7, 0.3])])
        res = eng._reachable_first(far)
        assert not res.grasps and res.stage == "reach"
        assert res.counts["unreachable_dropped"] == 2 and res.counts["unreachable_workspace"] == 2
        assert res.reason.startswith(
            "all 2 grasps checked are out of the arm's reach (the nearest is 1.61 m from the "
            "arm's base): 2 go outside the arm's workspace box (ReachConfig.workspace)"
        )
        near = GraspResult([_top_down([1.6, 0.0, 0.2]), _top_down([0.45, 0.0, 0.2])])
        res = eng._reachable_first(near)  # the reachable one is kept, the far one counted
        assert len(res.grasps) == 1 and res.reason is None and res.stage is None
        assert res.counts["unreachable_dropped"] == 1


def test_a_stale_plan_says_what_changed_the_scene() -> None:
    from robot_io.plans import grasp_plan

    with _engine() as eng:
        eng._prepare(
            "plan_grasp", grasp_plan(_top_down([0.45, 0, 0.2]).T_world_grasp, 0.03, np.eye(4))
        )
        eng._scene_changed("tracked mug moved")
        with pytest.raises(
            VerbRefusedError, match=r"went stale when the scene changed \(tracked mug moved\)"
        ):
            eng._do_execute("anything")
        eng._scene_changed("refined the moved region")  # the change that made it stale stays
        with pytest.raises(VerbRefusedError, match=r"stale when the scene changed \(tracked mug"):
            eng._do_execute("anything")
