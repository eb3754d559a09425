"""The engine's task verbs after a grasp, on a fake arm: what the hand holds, the refusals
that follow from it, the place spot check (free / occupied / off the table / out of reach,
each with its reason), and the held object's Gaussians moved to where it was put."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest
import torch

from app.engine import AppConfig, Engine, QueryResult, VerbRefusedError
from app.place import PlaceConfig, check_spot, place_motion
from app.sources import TableInfo
from grasp import Grasp, GraspResult
from robot_io.franky_robot import RobotConfig
from robot_io.plans import Move, MoveJoints, Plan, PlanConfig
from robot_io.robot import RobotState
from splat.query import Selection
from splat.scene import GaussianScene
from tests.app.test_engine import FakeSource

TABLE = TableInfo(center_xy_m=(0.5, 0.0), size_xy_m=(0.9, 0.8), height_m=0.0)
MUG_XY = (0.5, 0.12)
BOX_XY = (0.5, -0.12)


class FakeArm:
    """Joints that follow every move exactly (IK along the line), a hand that closes on
    whatever is between its fingers."""

    def __init__(self):
        from robot_io.reach import ReachChecker

        self.config = RobotConfig()
        self.reach = ReachChecker()
        self.q = np.array(self.config.home_q_rad)
        self.width_m = 0.08
        self.joint_moves = 0

    def state(self) -> RobotState:
        return RobotState(self.q.copy(), self.reach.fk(self.q), self.width_m)

    def move(self, T_base_ee, dynamics: float = 1.0) -> None:
        plan = Plan("move", "", (Move("to", np.asarray(T_base_ee)),), np.eye(4))
        self.q = self.reach.check_plan(plan, self.q, self.reach.fk(self.q)).q_path[-1]

    def move_joints(self, q) -> None:
        self.q = np.asarray(q, dtype=np.float64)
        self.joint_moves += 1

    def grasp(self, width_m: float, force_n: float) -> bool:
        self.width_m = 0.03  # blocked by the object
        return True

    def open(self, width_m: float = 0.08) -> None:
        self.width_m = width_m

    def stop(self) -> None:
        pass


def _cylinder(xy, radius_m, height_m, n=300, seed=0):
    rng = np.random.default_rng(seed)
    a, z = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.005, height_m, n)
    return np.stack([xy[0] + radius_m * np.cos(a), xy[1] + radius_m * np.sin(a), z], 1)


def _scene() -> tuple[GaussianScene, torch.Tensor]:
    gx, gy = np.meshgrid(np.arange(0.1, 0.9, 0.02), np.arange(-0.35, 0.35, 0.02))
    table = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
    mug = _cylinder(MUG_XY, 0.04, 0.10)
    box = _cylinder(BOX_XY, 0.03, 0.06, seed=1)
    means = np.concatenate([table, mug, box])
    scene = GaussianScene(
        torch.as_tensor(means, dtype=torch.float32),
        opacity_logits=torch.full((len(means),), 2.0),
    )
    mug_idx = torch.arange(len(table), len(table) + len(mug))
    return scene, mug_idx


def _top_down_grasp(xy, z_m=0.06) -> Grasp:
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # approach = world -z
    T[:3, 3] = (*xy, z_m)
    contacts = np.array([[xy[0], xy[1] + 0.035, z_m], [xy[0], xy[1] - 0.035, z_m]])
    return Grasp(T, 0.07, 0.9, contacts)


@pytest.fixture(scope="module")
def engine():
    src = FakeSource(robot=FakeArm())
    src.table = TABLE
    cfg = AppConfig(features="none", plan=replace(PlanConfig(), hold_s=0.0, settle_s=0.0))
    eng = Engine(src, cfg)
    eng.scene, mug_idx = _scene()
    eng.mug_idx = mug_idx
    yield eng
    eng.close()


def _select_and_grasp(eng: Engine, xy) -> None:
    """The mug selected (as a query would) and one top-down grasp on it proposed."""
    sel = Selection(eng.mug_idx, torch.ones(len(eng.mug_idx)), text="mug")
    with eng._lock:
        eng.query_result = QueryResult("mug", "", sel, None, (), eng.scene_version)
        eng.grasps = GraspResult([_top_down_grasp(xy)])
    prepared = eng.plan_grasp(0)
    result = eng.execute(prepared.plan_hash)
    assert result.ok, (result.reason, result.log)


def _mug_centre(eng: Engine) -> np.ndarray:
    return eng.scene.means[eng.mug_idx].mean(0).numpy()


def test_an_empty_hand_refuses_place_put_back_and_release(engine):
    assert engine.state().hand == {"holding": None, "since": None, "grasp_plan": None}
    for verb, kwargs in [
        ("plan_place", {"x_m": 0.4, "y_m": 0.0}),
        ("plan_put_back", {}),
        ("plan_release", {}),
    ]:
        with pytest.raises(VerbRefusedError, match=f"{verb}: the hand is empty: grasp"):
            engine.submit(verb, **kwargs)


def test_pick_then_the_spot_check_then_place_moves_the_gaussians_then_home(engine):
    c0 = _mug_centre(engine)
    _select_and_grasp(engine, MUG_XY)
    # The lifted mug's Gaussians rode up with the hand (the fake arm reaches its IK within
    # 0.2 mm of each pose).
    lift_m = engine.config.plan.lift_m
    np.testing.assert_allclose(_mug_centre(engine), c0 + np.array([0, 0, lift_m]), atol=1e-3)
    hand = engine.state().hand
    assert hand["holding"] == "mug" and hand["since"] is not None and hand["grasp_plan"]
    # While holding, a grasp (of this or anything else) and a drawer are refused.
    for verb, kwargs in [("plan_grasp", {"index": 0}), ("plan_open_drawer", {})]:
        with pytest.raises(VerbRefusedError, match="the hand holds mug: place or release it"):
            engine.submit(verb, **kwargs)

    with pytest.raises(VerbRefusedError, match=r"plan_place: \(\+0\.500, -0\.120\) m is occupied"):
        engine.plan_place(*BOX_XY)
    with pytest.raises(VerbRefusedError, match=r"off the table: the mug would reach 2\.\d cm past"):
        engine.plan_place(0.5, 0.38)
    with pytest.raises(VerbRefusedError, match="plan_place: place plan refused before any motion"):
        engine.plan_place(0.86, 0.0)  # on the table, past the arm's workspace
    with pytest.raises(ValueError, match="plan_place: x_m='a' is not a number"):
        engine.plan_place("a", 0.0)
    assert engine.state().hand["holding"] == "mug"

    before = engine.scene.means.clone()
    prepared = engine.plan_place(0.35, 0.15, yaw_deg=30.0)
    assert prepared.plan.kind == "place" and engine.prepared is prepared
    assert [s.label for s in prepared.plan.steps][-2:] == ["release", "retreat"]
    version = engine.scene_version
    result = engine.execute(prepared.plan_hash)
    assert result.ok, result.reason
    assert engine.state().hand["holding"] is None
    np.testing.assert_allclose(_mug_centre(engine), (0.35, 0.15, c0[2]), atol=1e-3)
    others = torch.ones(len(before), dtype=torch.bool)
    others[engine.mug_idx] = False
    assert torch.equal(engine.scene.means[others], before[others])
    assert engine.scene_version != version and engine.prepared is None
    assert engine.grasps is None  # the grasps pointed at where the mug was

    home = engine.plan_home()
    assert isinstance(home.plan.steps[-1], MoveJoints)
    assert engine.execute(home.plan_hash).ok
    np.testing.assert_allclose(engine.source.robot.q, RobotConfig().home_q_rad)


def test_release_empties_the_hand_and_the_object_falls_where_it_was_let_go(engine):
    c0 = _mug_centre(engine)
    _select_and_grasp(engine, (0.35, 0.15))
    lifted = engine.scene.means.clone()
    assert _mug_centre(engine)[2] > c0[2] + 0.05  # rode up with the lift
    prepared = engine.plan_release()
    assert prepared.plan.kind == "release"
    assert engine.execute(prepared.plan_hash).ok
    assert engine.state().hand["holding"] is None
    # Let go in the air, it falls straight down to the table it was picked from.
    np.testing.assert_allclose(_mug_centre(engine), c0, atol=1e-3)
    others = torch.ones(len(lifted), dtype=torch.bool)
    others[engine.mug_idx] = False
    assert torch.equal(engine.scene.means[others], lifted[others])


def test_a_chain_is_planned_from_where_each_step_ends(engine):
    sel = Selection(engine.mug_idx, torch.ones(len(engine.mug_idx)), text="mug")
    with engine._lock:
        engine.query_result = QueryResult("mug", "", sel, None, (), engine.scene_version)
        engine.grasps = GraspResult([_top_down_grasp((0.35, 0.15))])
    plans = engine.plan_chain(
        [("plan_grasp", {"index": 0}), ("plan_place", {"x_m": 0.45, "y_m": 0.2}), ("plan_home", {})]
    )
    assert [p.plan.kind for p in plans] == ["grasp", "place", "home"]
    assert engine.prepared.plan_hash == plans[0].plan_hash
    assert engine.state().hand["holding"] is None  # planned, nothing ran
    with pytest.raises(VerbRefusedError, match=r"step 2 \(plan_release\): plan_release: the hand"):
        engine.plan_chain([("plan_home", {}), ("plan_release", {})])


def test_spot_check_reasons_without_an_engine():
    mug = _cylinder(MUG_XY, 0.04, 0.10)
    M = place_motion(mug, 0.3, -0.2)
    moved = mug @ M[:3, :3].T + M[:3, 3]
    np.testing.assert_allclose(moved[:, :2].mean(0), (0.3, -0.2))
    box = _cylinder((0.3, -0.26), 0.02, 0.05)  # touching the side of the mug put there
    free = check_spot(moved, box[:0], np.ones(0), TABLE)
    assert free is None
    assert "is occupied" in check_spot(moved, box, np.ones(len(box)), TABLE)
    faint = check_spot(moved, box, np.full(len(box), 0.1), TABLE)
    assert faint is None  # floaters occupy nothing
    assert "table is not known" in check_spot(moved, box[:0], np.ones(0), None)
    raised = mug + np.array([0.0, 0.0, 0.05])
    why = check_spot(moved, box[:0], np.ones(0), TABLE, grasped_points=raised)
    assert re.search(r"stood 5\.\d cm above the table top", why)
    with pytest.raises(ValueError, match="margin_m must be >= 0"):
        PlaceConfig(margin_m=-1)


class DroppingArm(FakeArm):
    """The fake arm, whose hand can be made to lose what it holds on its next move (the
    fingers shut on nothing, as a slipped-out object leaves them)."""

    def __init__(self):
        super().__init__()
        self.drop_on_next_move = False

    def move(self, T_base_ee, dynamics: float = 1.0) -> None:
        super().move(T_base_ee, dynamics)
        if self.drop_on_next_move:
            self.width_m, self.drop_on_next_move = 0.0, False


def test_an_object_lost_on_the_way_stops_the_place_before_it_lets_go():
    """A carry whose hand closed on nothing after a move stops there as a drop: it neither
    lowers nor opens the hand (the chain's mug fell out of its handle pinch on the way and
    the place went on, 'placed' nothing, and the chain carried on)."""
    src = FakeSource(robot=DroppingArm())
    src.table = TABLE
    cfg = AppConfig(features="none", plan=replace(PlanConfig(), hold_s=0.0, settle_s=0.0))
    with Engine(src, cfg) as eng:
        eng.scene, eng.mug_idx = _scene()
        _select_and_grasp(eng, MUG_XY)
        prepared = eng.plan_place(0.35, 0.15)
        src.robot.drop_on_next_move = True
        result = eng.execute(prepared.plan_hash)
        assert not result.ok and result.error_kind == "drop", (result.reason, result.log)
        assert result.failed_step == "above-place", result.failed_step
        assert "slipped out of the hand on the way" in result.reason, result.reason
        assert not any(line.startswith(("place:", "release")) for line in result.log)
        assert eng.state().hand["holding"] is None
