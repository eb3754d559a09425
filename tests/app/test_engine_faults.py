"""Faults injected under the engine on franky-sim (issue 23): the robot's server falls silent
mid-motion (a pulled cable, or a server that died and came back)."""

from __future__ import annotations

import json
import os
import time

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


def _top_down(x_m: float, y_m: float, z_m: float) -> np.ndarray:
    """[4, 4] a top-down grasp frame at (x, y, z) [m] (approach = world -z)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (x_m, y_m, z_m)
    return T


class _Spy:
    """Records every command the engine sends to ``robot`` (motion and gripper)."""

    def __init__(self, robot):
        self.sent: list[str] = []
        for name in ("move", "move_joints", "grasp", "open"):
            real = getattr(robot, name)

            def record(*args, _name=name, _real=real, **kwargs):
                self.sent.append(_name)
                return _real(*args, **kwargs)

            setattr(robot, name, record)


@pytest.mark.sim
@pytest.mark.slow
def test_a_killed_server_mid_motion_fails_the_plan_and_the_next_verb_reconnects(tmp_path):
    """franky-sim's server runs as its own process (its ``franky-sim`` command), and it is
    killed (SIGKILL) while the hand descends: no restart of the app brings it back."""
    import threading

    from app.engine import AppConfig, Engine, VerbRefusedError
    from app.sources import Source
    from robot_io.franky_robot import FrankyRobot, RobotConfig
    from robot_io.plans import Plan, PlanConfig, grasp_plan
    from splat.scene import GaussianScene
    from tests.robot_io.sim_helpers import FrankySimProcess, free_loopback_address

    host = free_loopback_address()

    class ServerSource(Source):  # an FR3 by address, as `--robot IP` drives one
        kind = "robot"
        description = f"franky-sim server at {host}"
        T_world_base = np.eye(4)

        def __init__(self):
            # Short retries: the server stays dead for longer than this.
            self.robot = FrankyRobot(RobotConfig(hostname=host, reconnect_timeout_s=1.0))

    with FrankySimProcess(host) as server:
        source = ServerSource()
        spy = _Spy(source.robot)
        with Engine(source, AppConfig(features="none")) as engine:
            engine.scene = GaussianScene(torch.tensor([[0.8, 0.3, 0.0]]))
            plan = grasp_plan(_top_down(0.45, -0.1, 0.12), 0.03, np.eye(4), PlanConfig(hold_s=0.2))
            prepared = engine.submit("adopt_plan", plan=plan).result()
            z_pre = plan.steps[1].T_base_ee[2, 3]  # the pre-grasp, above the approach
            killed = threading.Event()
            sent_at_kill: list[int] = []

            def kill_while_descending() -> None:
                # The server's own clock: the hand's height it reports, not a wall-time delay.
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    approaching = spy.sent[-1:] == ["move"] and len(spy.sent) >= 3
                    if approaching and source.robot.state().T_base_ee[2, 3] < z_pre - 0.02:
                        sent_at_kill.append(len(spy.sent))
                        server.kill()
                        killed.set()
                        return
                    time.sleep(0.005)

            killer = threading.Thread(target=kill_while_descending, daemon=True)
            killer.start()
            result = engine.execute(prepared.plan_hash)
            killer.join(timeout=10)
            assert killed.is_set(), f"the server was never killed: {result}"
            assert not result.ok and result.error_kind == "connection", result
            assert "lost the connection" in result.reason and not result.recovered, result
            assert result.failed_step == "approach", result
            assert result.steps_done < len(plan.steps), result
            # No command went out after the one the link died under.
            assert len(spy.sent) == sent_at_kill[0], spy.sent
            st = engine.state()
            print(f"engine after the kill: {st.status}")  # the note's message (pytest -s)
            assert engine.prepared is None and st.hand["holding"] is None
            assert st.status.startswith("execution failed: lost the connection"), st.status
            # The approval is spent: the same plan is not run again.
            with pytest.raises(VerbRefusedError, match="no plan is prepared"):
                engine.execute(prepared.plan_hash)
            # While the server is down, the next verb says where it cannot reach the arm.
            with pytest.raises(RuntimeError, match=f"cannot connect to an FR3 at {host}"):
                engine.plan_home()
            assert "plan_home failed" in engine.state().status
            print(f"engine while the server is down: {engine.state().status}")
            # The server comes back (a fresh process, its arm at home); the same engine
            # reconnects on its next verb and moves, to the pre-grasp pose.
            server.start()
            pre = plan.steps[1]
            again = engine.submit("adopt_plan", plan=Plan("home", "", (pre,), np.eye(4))).result()
            out = engine.execute(again.plan_hash)
            assert out.ok, out
            T = source.robot.state().T_base_ee
            assert np.linalg.norm(T[:3, 3] - pre.T_base_ee[:3, 3]) < 0.005, T


@pytest.mark.sim
@pytest.mark.slow
def test_an_obstacle_in_the_path_trips_the_reflex_the_arm_recovers_and_the_plan_is_stale(
    tmp_path,
):
    """A block is put under the descending hand after the plan was made; the simulated FR3's
    contact reflex (SimConfig.reflex_force_n, which franky-sim lacks) aborts the motion."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from app.engine import AppConfig, Engine, VerbRefusedError
    from app.sources import SimSource, SimSourceConfig
    from robot_io.plans import PlanConfig, grasp_plan
    from splat.scene import GaussianScene

    spec = tmp_path / "spec.json"
    big = {"size_x_m": 0.14, "size_y_m": 0.14, "size_z_m": 0.08}  # wider than the open hand
    spec.write_text(
        json.dumps(
            {
                "name": "engine-reflex",
                "objects": [
                    {"type": "toy_block", "name": "block", "xy_m": [0.6, 0.3], "size": big}
                ],
            }
        )
    )
    source = SimSource(SimSourceConfig(spec=str(spec), reflex_force_n=30.0))
    world = source.world
    with Engine(source, AppConfig(features="none")) as engine:
        engine.scene = GaussianScene(torch.tensor([[0.8, 0.3, 0.0]]))
        plan = grasp_plan(
            _top_down(0.45, -0.1, 0.05), 0.03, world.T_world_base, PlanConfig(hold_s=0.2)
        )
        prepared = engine.submit("adopt_plan", plan=plan).result()
        T = np.eye(4)
        T[:3, 3] = (0.45, -0.1, world.T_world_base[2, 3] + 0.001)
        world.set_object_pose("block", T)  # into the descent, after the plan was made
        world.wait_sim(0.3)
        result = engine.execute(prepared.plan_hash)
        assert not result.ok and result.error_kind == "reflex", result
        assert "aborted by reflex" in result.reason and "cartesian_reflex" in result.reason
        assert result.recovered and "errors cleared" in result.reason, result
        assert result.failed_step == "approach" and result.steps_done == 2, result
        (_t_s, force_n), *more = world.reflexes
        assert not more and force_n > 30.0, world.reflexes
        assert engine.state().status == f"execution failed: {result.reason}"
        print(f"engine after the reflex: {engine.state().status}")  # the note's message
        # The arm stopped on the block, above the grasp, and holds there once the knock of
        # the impact has died out (it rang ~0.01 rad in the first 0.5 s of one run).
        world.wait_sim(0.5)
        z = world.ee_pose()[2, 3]
        assert z > plan.steps[2].T_base_ee[2, 3] + 0.02, z
        q = world.joint_positions()[:7].copy()
        world.wait_sim(0.5)
        # Held, not descending: it rests on a free block that it presses with ~30 N (the
        # block may creep; one run moved a joint 6.5 mrad), so the hand keeps its height.
        assert world.ee_pose()[2, 3] > z - 0.002, (z, world.ee_pose()[2, 3])
        np.testing.assert_allclose(world.joint_positions()[:7], q, atol=0.01)
        # The plan is stale: its approval is refused, and nothing moves.
        with pytest.raises(VerbRefusedError, match="no plan is prepared"):
            engine.execute(prepared.plan_hash)
        assert len(world.reflexes) == 1
        # Recovered: once the obstacle is taken away (backing out of the contact itself
        # tripped the reflex again in some runs), the next plan runs from where the arm
        # stopped.
        away = np.eye(4)
        away[:3, 3] = (0.6, 0.3, world.T_world_base[2, 3] + 0.001)
        world.set_object_pose("block", away)
        world.wait_sim(0.3)
        home = engine.plan_home()
        out = engine.execute(home.plan_hash)
        assert out.ok, (out.reason, world.reflexes)
        world.wait_sim(0.5)
        np.testing.assert_allclose(
            world.joint_positions()[:7], source.robot.config.home_q_rad, atol=0.01
        )
