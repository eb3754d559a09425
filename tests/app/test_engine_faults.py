"""Faults injected under the engine on franky-sim (issue 23): the robot's server falls silent
mid-motion (a pulled cable, or a server that died and came back)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

SPEC = {
    "name": "engine-faults",
    "objects": [{"type": "mug", "name": "mug", "xy_m": [0.5, 0.12], "yaw_deg": -90}],
}


@pytest.mark.sim
@pytest.mark.slow
def test_a_silent_server_mid_motion_fails_the_plan_and_the_next_verb_moves_again(tmp_path):
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.engine import AppConfig, Engine
    from app.sources import SimSource, SimSourceConfig
    from robot_io.plans import PlanConfig, grasp_plan
    from splat.scene import GaussianScene
    from tests.robot_io.sim_helpers import cable_pulled_while_descending

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps(SPEC))
    source = SimSource(SimSourceConfig(spec=str(spec)))
    world = source.world
    with Engine(source, AppConfig(features="none")) as engine:
        engine.scene = GaussianScene(torch.tensor([[0.8, 0.3, 0.0]]))  # none needed: no query
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # top-down, in free space beside the mug
        T[:3, 3] = (0.45, -0.1, 0.12)
        plan = grasp_plan(T, 0.03, world.T_world_base, PlanConfig(hold_s=0.2), target="mug")
        prepared = engine.submit("adopt_plan", plan=plan).result()
        with cable_pulled_while_descending(world):  # silent for 1.5 s on the way down
            result = engine.execute(prepared.plan_hash)
        assert not result.ok and result.error_kind == "connection", result
        assert "lost the connection" in result.reason and result.recovered
        # The plan stopped at the move that lost the link: no later step was sent.
        assert result.steps_done < len(plan.steps) and result.failed_step, result
        assert engine.prepared is None and engine.state().hand["holding"] is None
        q = world.joint_positions()[:7].copy()
        world.wait_sim(0.5)
        np.testing.assert_allclose(world.joint_positions()[:7], q, atol=2e-3)  # at rest
        # The same app, no restart: the next verb plans from where the arm stopped and moves.
        home = engine.plan_home()
        assert engine.execute(home.plan_hash).ok
        world.wait_sim(0.5)
        np.testing.assert_allclose(
            world.joint_positions()[:7], source.robot.config.home_q_rad, atol=0.01
        )
