"""The paper's task primitives executed on franky-sim: place, reset a moved object, pull a drawer.

Grasps come from the ground-truth part of a short wrist scan (as in ``test_execute_grasps``); the
plans run through the approval gate and the reach checks like every other plan, and the
simulator's ground truth says where the object ended up.
"""

from __future__ import annotations

import numpy as np
import pytest

from robot_io.plans import PlanConfig, drawer_plan, place_plan, reset_plan
from robot_io.sim.spec import ObjectSpec, SceneSpec
from tests.robot_io.sim_helpers import executor_on, go_home

SPEC = SceneSpec(
    name="task-plans-test",
    objects=(
        ObjectSpec("mug", "mug", xy_m=(0.5, 0.12), yaw_deg=-90.0),
        ObjectSpec("cabinet", "drawer", xy_m=(0.62, -0.32), yaw_deg=180.0),
    ),
)
FAST = PlanConfig(hold_s=0.2)


@pytest.fixture(scope="module")
def sim():
    with executor_on(SPEC) as sim:
        yield sim


def _best_plan(world, ex, robot, part: str, make, front_views: int = 0, config=None, approach=None):
    """The plan ``make(T_world_grasp, width_m)`` of the best grasp on the ground-truth
    ``part`` that the arm can follow (a grasp or its 180° twin), as the engine picks it;
    with ``approach`` [3], only grasps approaching within 30° of that direction."""
    from app.commands.execute import propose_sim_grasps
    from robot_io.reach import PlanRefusedError, reachable_plan

    result = propose_sim_grasps(
        world, robot, part, frames=5, front_views=front_views, config=config
    )
    assert result.grasps, result.reason
    grasps = result.grasps
    if approach is not None:
        grasps = [g for g in grasps if g.T_world_grasp[:3, 2] @ approach > np.cos(np.pi / 6)]
        assert grasps, f"no grasp on {part} approaches along {approach}"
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
def test_place_carries_the_mug_by_its_handle_and_puts_it_down(sim):
    world, robot, gate, ex, q_home = sim
    start = world.object_pose("mug")
    to = start[:3, 3] + np.array([-0.06, 0.08, 0.0])

    def make(T, w):
        return place_plan(T, w, start[:3, 3], to, world.T_world_base, FAST, target="mug")

    plan = _best_plan(world, ex, robot, "mug/handle", make)
    _run(world, gate, ex, plan)
    assert not world.finger_contacts()  # released
    go_home(world, robot, q_home, min_z_m=0.25)
    end = world.object_pose("mug")
    assert np.linalg.norm(end[:2, 3] - to[:2]) < 0.02, (end[:3, 3], to)
    assert end[2, 2] > 0.97  # standing upright on the table
    assert abs(end[2, 3] - start[2, 3]) < 0.005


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


@pytest.mark.sim
def test_pulling_the_drawer_handle_opens_the_drawer(sim):
    world, robot, gate, ex, q_home = sim
    world.set_drawer("drawer", 0.0)
    world.wait_sim(0.2)
    before = world.drawer_opening("drawer")
    from grasp import GraspConfig

    # The handle stands off the front: it is grasped from in front (straight towards the
    # front, fingers above and below the bar), not from above, and the scan arc (looking
    # down) needs views of the front to see it.
    sideways = GraspConfig(max_approach_angle_deg=None)
    n_world = world.object_pose("drawer")[:3, 0]  # the drawer opens along the cabinet's +x

    def make(T, w):
        return drawer_plan(T, w, n_world, 0.10, world.T_world_base, FAST, target="drawer")

    plan = _best_plan(world, ex, robot, "drawer/handle", make, 2, sideways, approach=-n_world)
    _run(world, gate, ex, plan)
    go_home(world, robot, q_home, min_z_m=0.25)
    assert world.drawer_opening("drawer") - before > 0.08, world.drawer_opening("drawer")
