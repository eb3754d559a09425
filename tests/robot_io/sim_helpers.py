"""A simulated FR3 behind an approval gate and an executor, shared by the execution tests."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from robot_io.approval import ApprovalGate


@contextmanager
def executor_on(spec) -> Iterator[tuple]:
    """``(world, robot, gate, executor, q_home)`` on a running franky-sim world of ``spec``."""
    from robot_io.execute import Executor
    from robot_io.franky_robot import FrankyRobot, RobotConfig
    from robot_io.sim.world import SimWorld

    with SimWorld(spec) as world:
        robot = FrankyRobot(RobotConfig(hostname=world.hostname))
        gate = ApprovalGate()
        ex = Executor(robot, gate, object_pose=world.object_pose, sleep=world.wait_sim)
        yield world, robot, gate, ex, robot.state().q


def go_home(world, robot, q_home, poses=None, *, min_z_m: float = 0.2) -> None:
    """Open, rise to at least ``min_z_m`` [m] (base), return to ``q_home``; put objects back."""
    robot.open(0.08)
    T = robot.state().T_base_ee.copy()
    T[2, 3] = max(T[2, 3], min_z_m)
    robot.move(T)
    robot.move_joints(q_home)
    for name, T_obj in (poses or {}).items():
        world.set_object_pose(name, T_obj)


@contextmanager
def cable_pulled_while_descending(world, *, drop_m: float = 0.02, silent_s: float = 1.5):
    """Within the block, once the hand has gone ``drop_m`` [m] below where it was, the
    robot's server goes silent for ``silent_s`` [s] (a pulled cable); it speaks again at
    the latest when the block ends."""
    z_start = world.ee_pose()[2, 3]
    done = threading.Event()

    def pull() -> None:
        while world.ee_pose()[2, 3] > z_start - drop_m and not done.is_set():
            time.sleep(0.005)
        if done.is_set():
            return
        world.pause_server()
        time.sleep(silent_s)
        world.resume_server()

    cable = threading.Thread(target=pull, daemon=True)
    cable.start()
    try:
        yield
    finally:
        done.set()
        cable.join(timeout=silent_s + 10)
        world.resume_server()
