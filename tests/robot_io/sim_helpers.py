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


class FrankySimProcess:
    """franky-sim's own server (its ``franky-sim`` command: a bare FR3 with a hand, no table)
    run as a process of its own on loopback address ``hostname``, so a test can kill it."""

    def __init__(self, hostname: str, *, start_timeout_s: float = 60.0):
        self.hostname = hostname
        self.start_timeout_s = start_timeout_s
        self.proc = None

    def start(self) -> FrankySimProcess:
        import os
        import subprocess
        import sys

        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": "egl"}
        cmd = [sys.executable, "-m", "franky_sim.run_server", "-s", "mujoco"]
        self.proc = subprocess.Popen(
            [*cmd, "--hostname", self.hostname],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        lines: list[str] = []
        deadline = time.monotonic() + self.start_timeout_s
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line and self.proc.poll() is not None:
                break
            lines.append(line)
            if "Connect to the server using" in line:
                # Drain the rest so the server never blocks on a full pipe.
                threading.Thread(target=self.proc.stdout.read, daemon=True).start()
                return self
        self.kill()
        raise RuntimeError(
            f"franky-sim's server on {self.hostname} did not start:\n{''.join(lines)}"
        )

    def kill(self) -> None:
        """SIGKILL: the process dies at once, mid-tick, its sockets closed by the kernel."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def __enter__(self) -> FrankySimProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.kill()


def free_loopback_address() -> str:
    """A 127.x.y.z address where nothing listens on franky's command port (1337)."""
    import random
    import socket

    rng = random.Random()
    for _ in range(50):
        host = f"127.{rng.randint(100, 250)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        with socket.socket() as s:
            try:
                s.bind((host, 1337))
            except OSError:
                continue
        return host
    raise RuntimeError("no free loopback address for a franky-sim server")
