"""The paper's reset primitive executed on franky-sim: a moved mug put back where it was.

The place and the drawer are tested where the operator reaches them: the place through
``graspsplats execute`` (test_execute_tasks) and the browser (test_operator_browser), the
drawer through the engine's verbs (test_engine_drawer), each judged by the simulator's truth.

Grasps come from the ground-truth part of a short wrist scan (as in ``test_execute_grasps``); the
plans run through the approval gate and the reach checks like every other plan, and the
simulator's ground truth says where the object ended up.
"""

from __future__ import annotations

import numpy as np
import pytest

from robot_io.plans import PlanConfig, reset_plan
from robot_io.sim.spec import ObjectSpec, SceneSpec
from tests.robot_io.sim_helpers import executor_on, go_home

SPEC = SceneSpec(
    name="task-plans-test",
    objects=(ObjectSpec("mug", "mug", xy_m=(0.5, 0.12), yaw_deg=-90.0),),
)
FAST = PlanConfig(hold_s=0.2)


@pytest.fixture(scope="module")
def sim():
    with executor_on(SPEC) as sim:
        yield sim


def _best_plan(world, ex, robot, part: str, make):
    """The plan ``make(T_world_grasp, width_m)`` of the best grasp on the ground-truth
    ``part`` that the arm can follow (a grasp or its 180° twin), as the engine picks it."""
    from app.commands.execute import propose_sim_grasps
    from robot_io.reach import PlanRefusedError, reachable_plan

    result = propose_sim_grasps(world, robot, part, frames=5)
    assert result.grasps, result.reason
    grasps = result.grasps
    st = robot.state()
    refusals = []
    for g in grasps[:10]:
        try:
            plan, _ = reachable_plan(
                ex.reach, lambda T, w=g.width_m: make(T, w), g.T_world_grasp, st.q, st.T_base_ee
            )
            return plan
        except PlanRefusedError as e:
            refusals.append(str(e))
    raise AssertionError(f"none of the top grasps on {part} is reachable: {refusals[:2]}")


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def _run(world, gate, ex, plan):
    res = ex.execute(plan, gate.issue(plan).token)
    assert res.ok, (plan.kind, res.reason, res.log)
    world.wait_sim(0.5)  # let the released object come to rest
    return res


@pytest.mark.sim
def test_reset_puts_a_moved_mug_back_where_it_was(sim):
    world, robot, gate, ex, q_home = sim
    home = world.object_pose("mug")
    c, s = np.cos(np.deg2rad(25.0)), np.sin(np.deg2rad(25.0))
    moved = home.copy()
    moved[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ home[:3, :3]
    moved[:3, 3] += [0.05, -0.04, 0.0]
    world.set_object_pose("mug", moved)
    world.wait_sim(0.3)
    now = world.object_pose("mug")

    def make(T, w):
        return reset_plan(T, w, now, home, world.T_world_base, FAST, target="mug")

    plan = _best_plan(world, ex, robot, "mug/handle", make)
    _run(world, gate, ex, plan)
    go_home(world, robot, q_home, min_z_m=0.25)
    end = world.object_pose("mug")
    assert np.linalg.norm(end[:2, 3] - home[:2, 3]) < 0.02, (end[:3, 3], home[:3, 3])
    dyaw = np.angle(np.exp(1j * (_yaw(end) - _yaw(home))))
    assert abs(np.rad2deg(dyaw)) < 8.0
