"""Grasps proposed on the ground-truth handle of a short wrist scan (``propose_sim_grasps``
of ``graspsplats execute``), executed on franky-sim: they lift, hold, and hold by the handle.

The executor alone (refusals, stops, recoveries) is tested in tests/robot_io/test_execute.py.
"""

from __future__ import annotations

import pytest

from app.commands.execute import propose_sim_grasps
from robot_io.plans import grasp_plan
from robot_io.scan import ScanConfig
from robot_io.sim.capture import capture_scan
from tests.robot_io.sim_helpers import executor_on, go_home
from tests.robot_io.test_execute import SPEC


@pytest.fixture(scope="module")
def sim():
    with executor_on(SPEC) as sim:
        yield sim


@pytest.mark.sim
def test_top_grasps_on_handles_lift_and_hold(sim):
    world, robot, gate, ex, q_home = sim
    start = {n: world.object_pose(n) for n in world.object_names}
    # One scan serves both handles: go_home puts every object back where it was scanned.
    scan = capture_scan(world, ScanConfig(frames=5), robot=robot)
    for obj, part in (("mug", "mug/handle"), ("screwdriver", "screwdriver/handle")):
        result = propose_sim_grasps(world, robot, part, scan=scan)
        assert result.grasps, result.reason
        g = result.grasps[0]
        plan = grasp_plan(g.T_world_grasp, g.width_m, world.T_world_base, target=obj)
        res = ex.execute(plan, gate.issue(plan).token)
        touching = world.finger_contacts()
        go_home(world, robot, q_home, start)
        assert res.ok, (obj, res.reason, res.log)
        assert res.lift_m >= 0.05 and res.held_lift_m >= 0.05 and res.held_s >= 3.0, res
        assert part in touching, touching  # held by the asked part, not the body
