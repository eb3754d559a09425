"""franky-sim's physics in a process of its own (robot_io.sim.physics): the shared state,
the mirror the parent reads, commands between steps, and the child's life and death."""

from __future__ import annotations

import mmap
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from robot_io.sim.physics import MEMFD_NAME, SharedState, config_to_json
from robot_io.sim.physics_main import config_from_json
from robot_io.sim.spec import ObjectSpec, SceneSpec

SPEC = SceneSpec(
    name="test-physics",
    objects=(
        ObjectSpec("toy_block", "block", xy_m=(0.5, -0.1), yaw_deg=20.0),
        ObjectSpec("cabinet", "drawer", xy_m=(0.62, -0.42), yaw_deg=180.0),
    ),
)


def _memfds() -> list[str]:
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if MEMFD_NAME in target:
            out.append(target)
    return out


def _state(nq: int = 3, nv: int = 2):
    mem = mmap.mmap(-1, SharedState.nbytes(nq, nv))
    return mem, SharedState(mem, nq, nv)


def test_a_published_state_reads_back_whole():
    mem, state = _state()
    data = SimpleNamespace(time=0.25, qpos=np.array([1.0, 2.0, 3.0]), qvel=np.array([4.0, 5.0]))
    seq = state.publish(data)
    out = np.empty(6)
    assert state.read(out) == seq == 2 and state.time_s == 0.25
    np.testing.assert_array_equal(out, [0.25, 1, 2, 3, 4, 5])
    state.release()
    mem.close()


def test_a_reader_waits_out_a_write_in_progress():
    """While the counter is odd (the writer is mid-state), a reader never returns."""
    mem, state = _state()
    state.publish(SimpleNamespace(time=1.0, qpos=np.ones(3), qvel=np.ones(2)))
    views = {  # the writer's side, by hand
        "seq": np.ndarray((1,), np.int64, mem, 0),
        "body": np.ndarray((6,), np.float64, mem, SharedState.HEADER_BYTES),
    }
    views["seq"][0] += 1  # a write begins: half of the new state is in
    views["body"][:3] = 7.0

    def finish() -> None:
        time.sleep(0.1)
        views["body"][3:] = 7.0
        views["seq"][0] += 1

    writer = threading.Thread(target=finish)
    writer.start()
    out = np.empty(6)
    assert state.read(out) == 4
    writer.join()
    np.testing.assert_array_equal(out, 7.0)  # the whole new state, not the half
    views.clear()
    state.release()
    mem.close()


def test_the_config_crosses_to_the_physics_process_unchanged(tmp_path):
    from robot_io.sim.world import BoardSpec, SimConfig

    board = BoardSpec(str(tmp_path / "b.png"), (0.2, 0.15), (0.4, 0.1), yaw_deg=10.0)
    cfg = replace(SimConfig(), board=board, reflex_force_n=30.0, width=320, realtime=2.0)
    assert config_from_json(config_to_json(cfg)) == cfg
    assert config_from_json(config_to_json(SimConfig())) == SimConfig()


def test_sim_config_rejects_an_unknown_process():
    from robot_io.sim.world import SimConfig

    with pytest.raises(ValueError, match="process"):
        SimConfig(process="thread")


@pytest.fixture(scope="module")
def world():
    os.environ.setdefault("MUJOCO_GL", "egl")
    from robot_io.sim.world import SimConfig, SimWorld

    with SimWorld(SPEC, SimConfig(process="own", reflex_force_n=30.0)) as w:
        yield w


@pytest.mark.sim
def test_the_physics_runs_in_another_process_and_keeps_simulated_time(world):
    assert world._physics.pid != os.getpid() and world._physics.niceness is not None
    t0 = world.sim_time_s
    world.wait_sim(0.2)
    assert world.sim_time_s >= t0 + 0.2


@pytest.mark.sim
def test_a_teleport_is_what_the_parent_reads_and_renders(world):
    """Paused, the world stands still: what the parent reads is exactly what was set."""
    world.pause_server()
    try:
        t = world.sim_time_s
        T = np.eye(4)
        T[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = (0.42, 0.2, 0.05)
        world.set_object_pose("block", T)
        np.testing.assert_allclose(world.object_pose("block"), T, atol=1e-12)
        world.set_drawer("drawer", 0.07)
        assert world.drawer_opening("drawer") == pytest.approx(0.07, abs=1e-12)
        frame = world.render("left")
        assert frame.stamp == t  # rendered from the state the child published, unstepped
        names = frame.labels.object_names
        assert (frame.labels.object_ids == names.index("block")).sum() > 50
        assert world.reflexes == []  # asked of the child, where the reflex runs
    finally:
        world.resume_server()
    world.wait_sim(0.3)  # the block falls the 5 cm to the table
    assert world.object_pose("block")[2, 3] == pytest.approx(0.0, abs=2e-3)
    world.set_drawer("drawer", 0.0)


@pytest.mark.sim
def test_a_world_from_another_spec_is_refused():
    os.environ.setdefault("MUJOCO_GL", "egl")
    from robot_io.sim.physics import PhysicsProcess, PhysicsProcessError
    from robot_io.sim.world import SimConfig, SimWorld

    cfg = SimConfig(hostname="127.0.0.77")
    before = _memfds()
    other = SimWorld(replace(SPEC, objects=SPEC.objects[:1]), cfg)
    sim, _ = other._new_simulator()
    sim.start()
    physics = PhysicsProcess(SPEC, cfg)
    try:
        with pytest.raises(PhysicsProcessError, match="another model"):
            physics.attach(sim.model, other._scene_xml)
    finally:
        physics.close()
        sim.cleanup()
    assert physics._proc.returncode is not None and _memfds() == before


@pytest.mark.sim
def test_a_dead_physics_process_is_a_clear_error_and_a_lost_link_and_stop_frees_all():
    from robot_io.franky_robot import FrankyRobot, MotionError, RobotConfig
    from robot_io.sim.physics import PhysicsProcessError
    from robot_io.sim.world import SimConfig, SimWorld

    before = _memfds()
    world = SimWorld(SPEC, SimConfig(hostname="127.0.0.78")).start()
    try:
        assert len(_memfds()) > len(before)  # the state's file (and its mapping's)
        robot = FrankyRobot(RobotConfig(hostname=world.hostname, reconnect_timeout_s=0.5))
        q = robot.state().q
        os.kill(world._physics.pid, signal.SIGKILL)
        world._physics._proc.wait(timeout=10)
        with pytest.raises(PhysicsProcessError, match="died with exit code -9"):
            world.joint_positions()
        with pytest.raises(PhysicsProcessError, match="died"):
            world.wait_sim(0.1)
        with pytest.raises(PhysicsProcessError, match="died"):
            world.set_drawer("drawer", 0.05)
        with pytest.raises(MotionError) as lost:  # as a killed franky-sim server reads
            robot.move_joints(q + 0.05)
        assert lost.value.kind == "connection" and not lost.value.recovered, lost.value
    finally:
        world.stop()
    assert _memfds() == before


@pytest.mark.sim
def test_the_physics_process_ends_with_its_parent(tmp_path):
    """A parent killed with SIGKILL closes nothing itself: the child sees the socket's end."""
    code = (
        "import os, sys, time\n"
        "from robot_io.sim.world import SimConfig, SimWorld\n"
        "from tests.robot_io.test_sim_physics import SPEC\n"
        "w = SimWorld(SPEC, SimConfig(hostname='127.0.0.79')).start()\n"
        "print(w._physics.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": os.getcwd()}
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, env=env)
    try:
        child = int(parent.stdout.readline())
        parent.kill()
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and os.path.exists(f"/proc/{child}"):
            with open(f"/proc/{child}/stat") as f:
                if f.read().split(") ")[1].startswith("Z"):
                    break  # exited; its parent (gone) never reaped it
            time.sleep(0.05)
        else:
            if os.path.exists(f"/proc/{child}"):
                os.kill(child, signal.SIGKILL)
                pytest.fail("the physics process outlived its parent by 10 s")
    finally:
        parent.kill()
        parent.wait(timeout=10)
