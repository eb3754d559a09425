"""franky-sim's physics and server loop in a process of its own (issues 23 and 26).

In the engine's process, the 1 kHz MuJoCo loop shares the GIL and the CPU with builds,
numba, torch and rendering: it stalled for ~1 s under load, the libfranka client lost its
UDP link, and the loop made an in-process build 1.7× slower. Here a child process builds the
same world from the same spec and config (the MJCF build is deterministic), serves the
libfranka protocol on loopback and steps the physics; after each step it publishes the
state into shared memory behind a sequence counter. The parent keeps its own compiled copy
of the model for rendering and queries, and sends the commands that change the world over a
socket; the child applies them between steps and answers once the new state is published.

Messages are JSON (no pickles); the state is a memfd (an anonymous file, gone when its last
user closes it or dies, so no segment can outlive a SIGKILL) mapped by both processes.
The child runs as ``python -m robot_io.sim.physics_main FD MEMFD PARENT_PID``
(:mod:`robot_io.sim.physics_main`); this module is what both sides share, and the parent's.
"""

from __future__ import annotations

import hashlib
import json
import mmap
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

MEMFD_NAME = "graspsplats-sim-state"  # how the state shows in /proc/<pid>/fd
START_TIMEOUT_S = 120.0  # the child imports MuJoCo and franky-sim and builds the world
CALL_TIMEOUT_S = 30.0  # a command is applied between two 1 ms steps: this is a dead child
PARENT_CHECK_TICKS = 200  # the child looks for its parent every this many steps (0.2 s)


class PhysicsProcessError(RuntimeError):
    """The physics process died, or does not answer; the simulated world must be restarted."""


# ---------------------------------------------------------------------- shared state
class SharedState:
    """One physics state (time, qpos [nq], qvel [nv]) in a shared mapping, behind a seqlock.

    The writer makes the counter odd, writes, makes it even; a reader copies and retries
    when the counter was odd or changed meanwhile, so it never keeps a half-written state.
    x86-64 keeps stores in program order and loads in program order, which a seqlock needs;
    on a weakly ordered CPU this would need fences.
    """

    HEADER_BYTES = 8  # int64 sequence counter

    def __init__(self, buf, nq: int, nv: int):
        self.nq, self.nv = nq, nv
        self._seq = np.ndarray((1,), np.int64, buf, 0)
        self._body = np.ndarray((1 + nq + nv,), np.float64, buf, self.HEADER_BYTES)

    @classmethod
    def nbytes(cls, nq: int, nv: int) -> int:
        return cls.HEADER_BYTES + 8 * (1 + nq + nv)

    def publish(self, data) -> int:
        """Write ``data``'s (MjData) time, qpos and qvel; returns the new (even) counter."""
        s = int(self._seq[0])
        self._seq[0] = s + 1
        b, nq = self._body, self.nq
        b[0] = data.time
        b[1 : 1 + nq] = data.qpos
        b[1 + nq :] = data.qvel
        self._seq[0] = s + 2
        return s + 2

    @property
    def seq(self) -> int:
        return int(self._seq[0])

    @property
    def time_s(self) -> float:
        return float(self._body[0])  # one aligned 8-byte load: never torn

    def read(self, out: np.ndarray) -> int:
        """Copy a whole state into ``out`` [1 + nq + nv]; returns its counter."""
        while True:
            s = int(self._seq[0])
            if not s & 1:
                out[:] = self._body
                if int(self._seq[0]) == s:
                    return s
            time.sleep(0)  # the writer is mid-state (a few µs): let it finish

    def release(self) -> None:
        """Drop the views on the buffer, so the mapping can be closed."""
        del self._seq, self._body


def model_signature(model, scene_xml: str) -> dict:
    """What the parent and the child must agree on: sizes, body names, the MJCF's hash."""
    import mujoco

    return {
        "nq": int(model.nq),
        "nv": int(model.nv),
        "bodies": [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(model.nbody)
        ],
        "xml_sha256": hashlib.sha256(scene_xml.encode()).hexdigest(),
    }


def config_to_json(config) -> dict:
    return asdict(config)


def send_msg(conn: Connection, msg: dict) -> None:
    conn.send_bytes(json.dumps(msg).encode())


def recv_msg(conn: Connection) -> dict:
    return json.loads(conn.recv_bytes())


def apply_set(model, data, qpos_idx, qpos_val, dof_idx) -> None:
    """Teleport: ``qpos[qpos_idx] = qpos_val``, ``qvel[dof_idx] = 0``, then the kinematics."""
    import mujoco

    data.qpos[np.asarray(qpos_idx, dtype=int)] = np.asarray(qpos_val, dtype=np.float64)
    data.qvel[np.asarray(dof_idx, dtype=int)] = 0.0
    mujoco.mj_forward(model, data)


# ---------------------------------------------------------------------- the parent's side
class PhysicsProcess:
    """The parent's handle on the physics process: spawn, attach, commands, state, stop."""

    def __init__(self, spec, config):
        import robot_io

        self._memfd = os.memfd_create(MEMFD_NAME)
        ours, theirs = socket.socketpair()
        # The child imports the same robot_io as this process (a worktree, not the install).
        root = str(Path(robot_io.__file__).resolve().parent.parent)
        env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]),
        }
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "robot_io.sim.physics_main", str(theirs.fileno()),
                 str(self._memfd), str(os.getpid())],
                pass_fds=(theirs.fileno(), self._memfd),
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
            )  # fmt: skip
        except BaseException:
            ours.close()
            os.close(self._memfd)
            raise
        finally:
            theirs.close()
        self._conn = Connection(ours.detach())
        self._call_lock = threading.Lock()
        self._map: mmap.mmap | None = None
        self.state: SharedState | None = None
        self.hostname: str | None = None
        self.niceness: int | None = None  # the child's nice value, as it reported it
        self._buf: np.ndarray | None = None
        self._seen = -1
        send_msg(self._conn, {"spec": spec.to_json(), "config": config_to_json(config)})

    @property
    def pid(self) -> int:
        return self._proc.pid

    def check_alive(self) -> None:
        code = self._proc.poll()
        if code is not None:
            raise PhysicsProcessError(
                f"franky-sim's physics process (pid {self._proc.pid}) died with exit code "
                f"{code}; the simulated world is gone: stop it and start a new one"
            )

    def _wait_reply(self, timeout_s: float, what: str) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            self.check_alive()
            try:
                if self._conn.poll(0.2):
                    msg = recv_msg(self._conn)
                    break
            except (EOFError, OSError) as e:
                self._proc.wait(timeout=5)  # it closed its end: it is exiting
                self.check_alive()
                raise PhysicsProcessError("franky-sim's physics process closed its pipe") from e
            if time.monotonic() > deadline:
                raise PhysicsProcessError(
                    f"franky-sim's physics process (pid {self._proc.pid}) did not answer "
                    f"{what} within {timeout_s:.0f} s"
                )
        if "error" in msg:
            raise PhysicsProcessError(f"franky-sim's physics process: {msg['error']}")
        return msg

    def attach(self, model, scene_xml: str) -> None:
        """Wait for the child's world, check it is this model, map the state, wait for it."""
        hello = self._wait_reply(START_TIMEOUT_S, "its start")
        mine = model_signature(model, scene_xml)
        theirs = hello["signature"]
        for key in ("xml_sha256", "nq", "nv", "bodies"):
            if mine[key] != theirs[key]:
                raise PhysicsProcessError(
                    f"the physics process built another model than this process ({key}: "
                    f"{theirs[key]!r} there, {mine[key]!r} here); the MJCF build must be "
                    "deterministic"
                )
        nq, nv = int(model.nq), int(model.nv)
        os.ftruncate(self._memfd, SharedState.nbytes(nq, nv))
        self._map = mmap.mmap(self._memfd, SharedState.nbytes(nq, nv))
        self.state = SharedState(self._map, nq, nv)
        self._buf = np.empty(1 + nq + nv)
        self.hostname, self.niceness = hello["hostname"], hello["nice"]
        with self._call_lock:
            send_msg(self._conn, {"op": "map"})
            self._wait_reply(START_TIMEOUT_S, "the state mapping")

    def call(self, op: str, **kwargs) -> dict:
        """Send one command; returns the child's reply once it has applied it (and published
        the state after it)."""
        with self._call_lock:
            self.check_alive()
            try:
                send_msg(self._conn, {"op": op, **kwargs})
            except OSError:
                self._proc.wait(timeout=5)
                self.check_alive()
                raise
            return self._wait_reply(CALL_TIMEOUT_S, op)

    def time_s(self) -> float:
        self.check_alive()
        return self.state.time_s

    def read_into(self, model, data) -> None:
        """Bring ``data`` (the parent's MjData) to the last published step: qpos, qvel,
        time, then the position stage (poses, contacts), only when a new step came."""
        import mujoco

        self.check_alive()
        if self.state.seq == self._seen:
            return
        buf, nq = self._buf, self.state.nq
        self._seen = self.state.read(buf)
        data.time = buf[0]
        data.qpos[:] = buf[1 : 1 + nq]
        data.qvel[:] = buf[1 + nq :]
        mujoco.mj_fwdPosition(model, data)

    def close(self) -> None:
        """End the child (a stop command, then SIGKILL if it hangs) and free the state."""
        if self._proc.poll() is None:
            try:
                with self._call_lock:
                    send_msg(self._conn, {"op": "stop"})
                self._proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self._proc.kill()
                self._proc.wait(timeout=10)
        self._conn.close()
        if self.state is not None:
            self.state.release()
            self.state = None
        if self._map is not None:
            self._map.close()
            self._map = None
        if self._memfd >= 0:
            os.close(self._memfd)
            self._memfd = -1
