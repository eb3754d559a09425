"""Task chains on the engine, on the fake arm of test_engine_tasks (and once on franky-sim):
one approval of the chain's hash runs every step in order; a step that fails stops the
chain, which says which and why, with the hand and the Gaussians as the steps that really
ran left them; a chain approved step by step; a stale or another chain refused before
anything moves; a cancel between a plan's steps leaves the hand as the steps that ran left
it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from app.engine import AppConfig, Engine, QueryResult, VerbRefusedError, chain_hash
from grasp import GraspResult
from robot_io.execute import ExecuteConfig
from robot_io.franky_robot import MotionError, RobotConfig
from robot_io.plans import PlanConfig
from splat.query import Selection
from tests.app.test_engine import FakeSource
from tests.app.test_engine_tasks import TABLE, FakeArm, _scene, _top_down_grasp

MUG_XY = (0.35, 0.15)
PLACE_XY = (0.45, 0.2)
STEPS = [("plan_grasp", {"index": 0}), ("plan_place", {"x_m": PLACE_XY[0], "y_m": PLACE_XY[1]})]
STEPS += [("plan_home", {})]


class FailingArm(FakeArm):
    """The fake arm, whose next move can be made to stop in a reflex (as a collision would)."""

    def __init__(self):
        super().__init__()
        self.fail_next_move = False

    def move(self, T_base_ee, dynamics: float = 1.0) -> None:
        if self.fail_next_move:
            self.fail_next_move = False
            raise MotionError("reflex: cartesian reflex (test)", "reflex", True)
        super().move(T_base_ee, dynamics)


def chain_engine() -> Engine:
    """An engine on the failing fake arm over test_engine_tasks' tabletop, with the mug
    selected (as a query would) and one top-down grasp on it proposed."""
    src = FakeSource(robot=FailingArm())
    src.table = TABLE
    cfg = AppConfig(features="none", plan=replace(PlanConfig(), hold_s=0.0, settle_s=0.0))
    eng = Engine(src, cfg)
    eng.scene, eng.mug_idx = _scene()
    sel = Selection(eng.mug_idx, torch.ones(len(eng.mug_idx)), text="mug")
    eng.query_result = QueryResult("mug", "", sel, None, (), eng.scene_version)
    eng.grasps = GraspResult([_top_down_grasp(MUG_XY)])
    return eng


@pytest.fixture
def engine():
    eng = chain_engine()
    yield eng
    eng.close()


def _mug_xy(eng: Engine) -> np.ndarray:
    return eng.scene.means[eng.mug_idx].mean(0).numpy()[:2]


def test_one_approval_runs_the_chain_to_its_end(engine):
    plans = engine.plan_chain(STEPS)
    chain = engine.chain
    assert chain.chain_hash == chain_hash([p.plan_hash for p in plans])
    assert [p.plan_hash for p in chain.steps] == [p.plan_hash for p in plans]
    assert engine.state().chain["done"] == 0 and engine.state().hand["holding"] is None
    result = engine.execute_chain(chain.chain_hash)
    assert result.ok, result.reason
    assert [r.kind for r in result.results] == ["grasp", "place", "home"]
    assert all(r.ok for r in result.results) and result.first_step == 1
    assert engine.chain.done == 3 and engine.chain.failed is None
    assert engine.state().hand["holding"] is None
    np.testing.assert_allclose(
        _mug_xy(engine), PLACE_XY, atol=1e-3
    )  # rode with the fake arm (IK within 0.2 mm)
    np.testing.assert_allclose(engine.source.robot.q, RobotConfig().home_q_rad)
    assert engine.prepared is None  # nothing left to approve
    with pytest.raises(VerbRefusedError, match="has run to its end; plan a new one"):
        engine.execute_chain(chain.chain_hash)


def test_a_failing_step_stops_the_chain_and_the_hand_keeps_what_it_holds(engine):
    arm = engine.source.robot
    engine.plan_chain(STEPS)
    lifted = {}

    def reflex_after_the_grasp(ev):  # on the worker, between the chain's steps
        if ev.kind == "executed" and ev.data["result"].kind == "grasp":
            arm.fail_next_move = True
            lifted["means"] = engine.scene.means[engine.mug_idx].clone()  # rode up with it

    engine.add_listener(reflex_after_the_grasp)
    result = engine.execute_chain(engine.chain.chain_hash)
    assert not result.ok and result.failed_step == 2
    assert result.reason.startswith("step 2 (place): reflex: cartesian reflex (test) at ")
    assert [(r.kind, r.ok) for r in result.results] == [("grasp", True), ("place", False)]
    assert engine.chain.failed["step"] == 2 and engine.chain.done == 1
    assert "stopped at step 2 (place)" in engine.state().status
    # The place stopped at its first move: the mug is still in the hand, its Gaussians
    # where the grasp's lift left them, and the home step never ran.
    assert engine.state().hand["holding"] == "mug"
    assert torch.equal(engine.scene.means[engine.mug_idx], lifted["means"])
    assert arm.joint_moves == 0
    with pytest.raises(VerbRefusedError, match="stopped at step 2; plan again"):
        engine.submit("execute_chain", chain_hash=engine.chain.chain_hash)
    # The engine goes on from what really happened: the held mug can be put down.
    release = engine.plan_release()
    assert engine.execute(release.plan_hash).ok
    assert engine.state().hand["holding"] is None


def test_each_step_approved_on_its_own_then_the_rest_at_once(engine):
    plans = engine.plan_chain(STEPS)
    h = engine.chain.chain_hash
    assert engine.prepared.plan_hash == plans[0].plan_hash
    assert engine.execute(plans[0].plan_hash).ok
    # The chain moved on, and its next step is the plan to approve now.
    assert engine.chain.done == 1 and engine.prepared.plan_hash == plans[1].plan_hash
    with pytest.raises(VerbRefusedError, match="from step 1, its next step now is 2"):
        engine.submit("execute_chain", chain_hash=h, from_step=0)
    result = engine.execute_chain(h, from_step=1)
    assert result.ok and result.first_step == 2
    assert [r.kind for r in result.results] == ["place", "home"]
    np.testing.assert_allclose(
        _mug_xy(engine), PLACE_XY, atol=1e-3
    )  # rode with the fake arm (IK within 0.2 mm)


def test_a_stale_or_another_chain_is_refused_before_anything_moves(engine):
    arm = engine.source.robot
    engine.plan_chain(STEPS)
    h = engine.chain.chain_hash
    with pytest.raises(VerbRefusedError, match="the chain changed since you looked"):
        engine.submit("execute_chain", chain_hash="0" * 64)
    with pytest.raises(VerbRefusedError, match="the chain changed since you looked"):
        engine.submit("execute_chain", chain_hash=None)
    q = arm.q.copy()
    engine._scene_changed("a tracked object moved (test)")
    with pytest.raises(VerbRefusedError, match=r"the scene changed since chain .* was planned"):
        engine.submit("execute_chain", chain_hash=h)
    engine.plan_chain(STEPS)  # planned again: approvable again, under a hash of its own
    with engine._lock:
        engine.query_result = replace(engine.query_result, object_text="cup")
    with pytest.raises(VerbRefusedError, match="the selection changed since chain"):
        engine.submit("execute_chain", chain_hash=engine.chain.chain_hash)
    np.testing.assert_array_equal(arm.q, q)
    assert engine.last_execution is None
    with pytest.raises(VerbRefusedError, match=r"step 2 \(plan_release\)"):
        engine.plan_chain([("plan_home", {}), ("plan_release", {})])
    assert engine.chain is None  # a chain that could not be planned leaves none to approve


def test_a_cancel_between_steps_leaves_the_hand_as_the_steps_left_it(engine):
    """The operator's Cancel during a grasp: no step follows, and the close that ran
    before it is known to the engine (the hand holds the mug)."""
    prepared = engine.plan_grasp(0)
    labels = [s.label for s in prepared.plan.steps]
    after_close = labels.index("close") + 1

    def cancel_during_the_close(ev):  # heard as the close starts; the next report stops it
        if ev.kind == "progress" and ev.verb == "execute" and ev.data["done"] == after_close - 1:
            engine.cancel()

    engine.add_listener(cancel_during_the_close)
    result = engine.execute(prepared.plan_hash)
    assert not result.ok and result.error_kind == "stopped"
    assert result.reason.startswith("cancelled") and result.steps_done == after_close
    assert result.failed_step == labels[after_close]
    assert engine.state().hand["holding"] == "mug"


def test_a_scene_change_under_a_running_chain_stops_it_before_the_next_step(engine):
    """Only the chain's own steps may change the scene while it runs: any other change (a
    tracked move, say) leaves the rest of it planned on a scene that is gone."""
    engine.plan_chain(STEPS)

    def moved_after_the_grasp(ev):
        if ev.kind == "executed" and ev.data["result"].kind == "grasp":
            engine._scene_changed("the box was moved (test)")

    engine.add_listener(moved_after_the_grasp)
    result = engine.execute_chain(engine.chain.chain_hash)
    assert not result.ok and result.failed_step == 2 and len(result.results) == 1
    assert "step 2 (place): refused before any motion: the scene changed" in result.reason
    assert engine.state().hand["holding"] == "mug" and engine.prepared is None


@pytest.mark.sim
@pytest.mark.slow
def test_a_chain_runs_to_its_end_on_franky_sim(tmp_path):
    """Pick the mug by its handle → put it back → home, one approval, on the simulated FR3;
    the simulator's ground truth (judges only) says the mug stands where it stood, let go,
    with the arm home. The grasps come from the ground-truth handle of a short wrist scan,
    as in test_task_plans (no build: the chain is what is under test)."""
    import json

    from app.commands.execute import propose_sim_grasps
    from app.sources import SimSource, SimSourceConfig
    from splat.scene import GaussianScene

    spec = {"name": "chain-test", "objects": [{"type": "mug", "name": "mug", "xy_m": [0.5, 0.12]}]}
    spec["objects"][0]["yaw_deg"] = -90
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    src = SimSource(SimSourceConfig(spec=str(tmp_path / "spec.json")))
    hold = replace(PlanConfig(), hold_s=0.5)  # a short hold, judged as one
    cfg = AppConfig(features="none", plan=hold, execute=ExecuteConfig(min_hold_s=0.5))
    with Engine(src, cfg) as eng:
        world, start = src.world, src.world.object_pose("mug")
        grasps = propose_sim_grasps(world, src.robot, "mug/handle", frames=3)
        assert grasps.grasps, grasps.reason
        # No Gaussians of the mug: a put-back carries it back by the grasp's own pose.
        eng.scene = GaussianScene(torch.zeros((1, 3)))
        none = Selection(torch.zeros(0, dtype=torch.long), torch.zeros(0), text="mug")
        eng.query_result = QueryResult("mug", "handle", none, None, (), eng.scene_version)
        eng.grasps = eng._reachable_first(grasps)  # as propose_grasps leaves them
        eng.plan_chain([("plan_grasp", {"index": 0}), ("plan_put_back", {}), ("plan_home", {})])
        result = eng.execute_chain(eng.chain.chain_hash)
        assert result.ok, (result.reason, [r.log for r in result.results])
        assert [r.kind for r in result.results] == ["grasp", "reset", "home"]
        assert result.results[0].lift_m >= cfg.execute.min_lift_m  # judged on the sim's truth
        assert eng.state().hand["holding"] is None
        world.wait_sim(0.5)  # let the mug come to rest
        end = world.object_pose("mug")
        assert np.linalg.norm(end[:2, 3] - start[:2, 3]) < 0.02, (end[:3, 3], start[:3, 3])
        assert end[2, 2] > 0.97 and not world.finger_contacts()
        home = np.asarray(src.robot.config.home_q_rad)
        assert np.max(np.abs(src.robot.state().q - home)) < 0.02


def test_what_was_put_in_the_opened_drawer_slides_in_with_it_when_pushed_shut(engine):
    """A place into the opened drawer (its plan says ``in_drawer``) puts the mug among what
    the drawer holds: the push that shuts the drawer slides the mug's Gaussians in with the
    drawer's, and the table's stay. (The drawer's state is set as a pull leaves it: the pull
    needs a drawer query, which test_engine_drawer runs on franky-sim.)"""
    from robot_io.plans import Plan

    eng = engine
    n = len(eng.scene)
    drawer = torch.zeros(n, dtype=torch.bool)
    drawer[n - 300 :] = True  # the scene's box stands in for the drawer
    res = eng.execute(eng.plan_grasp(0).plan_hash)
    assert res.ok, res.reason
    T_handle = _top_down_grasp((0.55, -0.12)).T_world_grasp
    eng._drawer = {
        "T_world_grasp": T_handle,
        "width_m": 0.02,
        "n_world": np.array([-1.0, 0.0, 0.0]),  # it opens towards the robot
        "opening_m": 0.1,
        "face_m": None,
        "plan": "a pull",
        "mask": drawer,
    }
    placed = eng.plan_place(0.6, -0.22).plan
    into = Plan(placed.kind, placed.target, placed.steps, placed.T_world_base)
    into.meta.update(placed.meta, in_drawer=True)
    res = eng.execute(eng.submit("adopt_plan", plan=into).result().plan_hash)
    assert res.ok, res.reason
    mug0, box0 = _mug_xy(eng), eng.scene.means[drawer].mean(0).numpy()[:2]
    table0 = eng.scene.means[: n - 600].clone()
    res = eng.execute(eng.plan_close_drawer().plan_hash)
    assert res.ok, res.reason
    slid = 0.1 - eng.config.plan.push_stop_m  # a push short of the closed stop
    np.testing.assert_allclose(_mug_xy(eng) - mug0, [slid, 0.0], atol=1e-5)
    np.testing.assert_allclose(
        eng.scene.means[drawer].mean(0).numpy()[:2] - box0, [slid, 0.0], atol=1e-5
    )
    assert torch.equal(eng.scene.means[: n - 600], table0)
