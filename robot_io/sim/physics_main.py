"""The physics process (see :mod:`robot_io.sim.physics`): it builds the world of the spec and
config it is sent, serves franky-sim's protocol on loopback, steps the physics, publishes
each step's state and applies the parent's commands between steps.

Run by :class:`robot_io.sim.physics.PhysicsProcess` as
``python -m robot_io.sim.physics_main FD MEMFD PARENT_PID``: FD is its end of the command
socket, MEMFD the shared state's file.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import sys
import time
from multiprocessing.connection import Connection

from robot_io.sim.physics import (
    PARENT_CHECK_TICKS,
    SharedState,
    apply_set,
    model_signature,
    recv_msg,
    send_msg,
)


def config_from_json(d: dict):
    """The :class:`~robot_io.sim.world.SimConfig` that
    :func:`robot_io.sim.physics.config_to_json` wrote."""
    from robot_io.sim.arm_mend import ArmMendConfig
    from robot_io.sim.world import BoardSpec, FixedCameraSpec, SimConfig

    d = dict(d)
    if d.get("arm") is not None:
        d["arm"] = ArmMendConfig(**d["arm"])
    d["wrist_offset_m"] = tuple(d["wrist_offset_m"])
    d["fixed_cameras"] = tuple(
        FixedCameraSpec(c["name"], tuple(c["eye_m"]), tuple(c["target_m"]))
        for c in d["fixed_cameras"]
    )
    if d["board"] is not None:
        b = d["board"]
        d["board"] = BoardSpec(
            b["image_path"], tuple(b["size_m"]), tuple(b["center_xy_m"]), b["yaw_deg"],
            b["thickness_m"],
        )  # fmt: skip
    return SimConfig(**d)


def _set_niceness(increment: int) -> int:
    # Lowering the nice value needs root (CAP_SYS_NICE); without it the loop runs at the
    # parent's. Nice, not SCHED_FIFO: a real-time loop that overran could starve the machine.
    with contextlib.suppress(PermissionError):
        os.nice(increment)
    return os.nice(0)


def _serve(conn: Connection, memfd: int, parent_pid: int) -> None:
    from robot_io.sim.spec import parse_spec
    from robot_io.sim.world import SimWorld

    first = recv_msg(conn)
    config = config_from_json(first["config"])
    nice = _set_niceness(config.physics_nice)  # before any thread exists: they inherit it
    world = SimWorld(parse_spec(first["spec"], source="physics process"), config)
    sim, robot = world._new_simulator()
    server = world._serve(sim)
    model, data = sim.model, sim.data
    state_map = None
    state = None
    try:
        send_msg(conn, {
            "signature": model_signature(model, world._scene_xml),
            "hostname": robot.hostname,
            "nice": nice,
        })  # fmt: skip
        realtime = config.realtime if config.realtime > 0 else False
        running, tick = True, 0
        while True:
            while conn.poll():  # commands, between two steps
                msg = recv_msg(conn)  # EOFError: the parent is gone
                op = msg["op"]
                reply: dict = {}
                if op == "stop":
                    return
                if op == "map":
                    state_map = mmap.mmap(memfd, SharedState.nbytes(model.nq, model.nv))
                    state = SharedState(state_map, model.nq, model.nv)
                elif op == "set":
                    apply_set(model, data, msg["qpos_idx"], msg["qpos_val"], msg["dof_idx"])
                elif op == "pause":
                    running = False
                elif op == "resume":
                    running = True
                elif op == "reflexes":
                    reflex = world._reflex
                    reply["events"] = [] if reflex is None else [list(e) for e in reflex.events]
                else:
                    reply["error"] = f"unknown command {op!r}"
                if state is not None:
                    reply["seq"] = state.publish(data)
                send_msg(conn, reply)
            if state is None:  # nothing runs until the parent reads the state
                time.sleep(0.001)
                continue
            if running:
                server.run_once(realtime)
                state.publish(data)
            else:  # paused: the arm is silent, and the world stands still, as in-process
                time.sleep(0.001)
            tick += 1
            if tick % PARENT_CHECK_TICKS == 0 and os.getppid() != parent_pid:
                return  # orphaned (the parent was killed before it could close the socket)
    except (EOFError, ConnectionError):
        return  # the parent closed the socket or died
    finally:
        server.cleanup()
        sim.cleanup()
        if state is not None:
            state.release()
        if state_map is not None:
            state_map.close()


def main(argv: list[str] | None = None) -> None:
    fd, memfd, parent_pid = (int(a) for a in (argv or sys.argv[1:]))
    conn = Connection(fd)
    try:
        _serve(conn, memfd, parent_pid)
    except Exception as e:  # tell the parent what went wrong, then fail
        with contextlib.suppress(OSError):
            send_msg(conn, {"error": f"{type(e).__name__}: {e}"})
        raise
    finally:
        conn.close()


if __name__ == "__main__":
    main()
