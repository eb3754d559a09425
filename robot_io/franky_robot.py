"""The franky backend of :class:`robot_io.robot.Robot`: a real FR3, or franky-sim on loopback.

Nothing here knows whether the other end is hardware or the simulator; that is the point.
"""

from __future__ import annotations

import contextlib
import ipaddress
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from robot_io.geometry import PLAN_POSE_ATOL, is_rigid, nearest_rigid
from robot_io.robot import RobotState


@dataclass(frozen=True)
class RobotConfig:
    """How GraspSplats talks to the arm."""

    hostname: str = "127.0.0.1"  # FR3 control box address, or franky-sim's loopback address
    relative_dynamics_factor: float = 0.15  # scales franky's max velocity/acceleration/jerk (0, 1]
    gripper_speed_mps: float = 0.05  # finger speed for open/grasp [m/s]
    grasp_force_n: float = 40.0  # default grasp force [N]
    # The grasp is commanded to close until the fingers are blocked (plans command a width
    # narrower than the object), so the hand's own success test must accept any width up to
    # the full opening; whether the object is held is judged from the width afterwards.
    grasp_epsilon_inner_m: float = 0.005  # fingers may end this much inside the command [m]
    grasp_epsilon_outer_m: float = 0.08  # ... and this much outside it (full opening) [m]
    realtime: str = "auto"  # "enforce" | "ignore" | "auto" (ignore on loopback, enforce otherwise)
    reconnect_timeout_s: float = 10.0  # how long to keep retrying after a connection loss [s]
    # franky's trajectory generator (Ruckig) now and then fails to compute a motion from the
    # arm's exact state ("Motion planner failed with error code -111", its synchronisation
    # step; CI met it mid-scan): a numeric failure at that state, not a fault of the target.
    # A single-target motion (move, move_joints) that fails so is issued again to the same
    # target from where the arm stopped, this many times; 0 reports the first failure. A
    # failure the target itself causes fails every try and is reported as kind "planner".
    planner_retries: int = 2
    # Where "home" sends the arm (a joint-space move) [rad]: franky-sim's "home" keyframe,
    # where the simulated arm starts; set the real arm's own here.
    home_q_rad: tuple[float, ...] = (0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853)


class MotionError(RuntimeError):
    """A motion that did not finish; ``kind`` says why, ``recovered`` whether the arm is usable.

    kind: ``"reflex"`` (the arm's safety reflex or another control error; errors were cleared),
    ``"connection"`` (the link to the arm dropped; franky reconnected when ``recovered``),
    ``"stopped"`` (``FrankyRobot.stop()`` was called while it ran),
    ``"gripper"`` (the hand refused or failed a command; the arm itself is unaffected),
    ``"planner"`` (franky's trajectory generator failed on every try; errors were cleared).
    """

    def __init__(self, message: str, kind: str, recovered: bool):
        super().__init__(message)
        self.kind = kind
        self.recovered = recovered


def _realtime_config(cfg: RobotConfig):
    import franky

    mode = cfg.realtime
    if mode == "auto":
        try:
            loopback = ipaddress.ip_address(cfg.hostname).is_loopback
        except ValueError:
            loopback = cfg.hostname == "localhost"
        mode = "ignore" if loopback else "enforce"
    if mode not in ("enforce", "ignore"):
        raise ValueError(
            f"RobotConfig.realtime must be 'enforce', 'ignore' or 'auto', not {mode!r}"
        )
    return franky.RealtimeConfig.Enforce if mode == "enforce" else franky.RealtimeConfig.Ignore


@contextlib.contextmanager
def _scheduling_kept(enforce: bool):
    """Undo libfranka's real-time promotion of the calling thread once the call returns.

    libfranka moves the thread that connects (and runs a control loop) to SCHED_FIFO 99
    whenever the process may, even with ``RealtimeConfig.Ignore``; it only stops raising when
    it may not. Run as root (containers, CI), the caller - often a program's main thread -
    then stays at the top real-time priority, and every process it starts inherits it: a
    browser or a solver started afterwards ran its busy threads at FIFO 99 and starved the
    2-core machine (load over 100, the simulated arm stalled). Without real-time
    (``ignore``) the thread gets its old policy back; with it (``enforce``, a real arm), the
    priority stays and only children stop inheriting it (``SCHED_RESET_ON_FORK``).
    """
    if not hasattr(os, "sched_getscheduler"):  # not Linux: nothing to keep
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        yield
    finally:
        now = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
        with contextlib.suppress(OSError):  # no permission: nothing was promoted either
            if not enforce:
                if now != policy:
                    os.sched_setscheduler(0, policy, param)
            elif now in (os.SCHED_FIFO, os.SCHED_RR):
                os.sched_setscheduler(0, now | os.SCHED_RESET_ON_FORK, os.sched_getparam(0))


class FrankyRobot:
    """An FR3 with a Franka Hand, driven through franky."""

    _enforce_rt = False  # set on connecting: real-time scheduling was asked for (enforce)

    def __init__(self, config: RobotConfig = RobotConfig()):
        import franky

        if not 0 < config.relative_dynamics_factor <= 1:
            raise ValueError(
                f"relative_dynamics_factor must be in (0, 1], got {config.relative_dynamics_factor}"
            )
        if len(config.home_q_rad) != 7:
            raise ValueError(f"home_q_rad must be 7 joint angles [rad], got {config.home_q_rad}")
        if config.planner_retries < 0:
            raise ValueError(f"planner_retries must be >= 0, got {config.planner_retries}")
        self.config = config
        self._franky = franky
        self._stop_requested = threading.Event()
        self._link_lock = threading.Lock()
        self._connect()

    def _connect(self) -> None:
        franky, config = self._franky, self.config
        realtime = _realtime_config(config)
        self._enforce_rt = realtime == franky.RealtimeConfig.Enforce
        robot = None
        try:
            with _scheduling_kept(self._enforce_rt):
                robot = franky.Robot(config.hostname, realtime_config=realtime)
            gripper = franky.Gripper(config.hostname)
        except Exception as e:  # franky raises its own types; say where we tried to connect
            del robot  # a half-made link (arm without hand) must not block the next try
            raise RuntimeError(f"cannot connect to an FR3 at {config.hostname}: {e}") from e
        robot.relative_dynamics_factor = config.relative_dynamics_factor
        # Both or neither: _linked() reconnects while either is missing.
        self._robot, self._gripper = robot, gripper

    def reconnect(self, timeout_s: float | None = None) -> None:
        """Open a fresh connection to the arm and gripper, retrying for ``timeout_s`` [s].

        libfranka drops its TCP session after a network timeout, so after a connection loss
        the only way back is a new ``franky.Robot``; the rest of the program keeps running.
        """
        deadline = time.monotonic() + (
            self.config.reconnect_timeout_s if timeout_s is None else timeout_s
        )
        # Close the dead session first: the arm (and franky-sim) serves one client at a time,
        # and would leave the new connection waiting behind the old one.
        # Until a connection is made, no arm: the next command tries again (_linked).
        self._robot = self._gripper = None
        while True:
            try:
                self._connect()
                return
            except RuntimeError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def _linked(self) -> None:
        """Reconnect first when the link was lost and reconnecting then failed (the arm or
        franky-sim's server was down): the next command, not a restart, brings it back.
        Raises ``RuntimeError`` naming the address when the arm is still unreachable."""
        if self._robot is None:  # _connect sets the arm and the hand together, or neither
            with self._link_lock:  # one reconnect at a time (a view may read the state too)
                if self._robot is None:
                    self.reconnect()

    def state(self) -> RobotState:
        """The arm's joints, pose and finger width now; a broken link raises
        :class:`MotionError` (kind ``"connection"``) after one reconnect, like a motion."""
        self._linked()
        try:
            cs = self._robot.current_cartesian_state
            return RobotState(
                q=np.asarray(self._robot.current_joint_state.position, dtype=np.float64),
                T_base_ee=np.asarray(cs.pose.end_effector_pose.matrix, dtype=np.float64),
                gripper_width_m=float(self._gripper.width),
            )
        except Exception as e:
            if not self._link_broken(e):
                raise
            with self._link_lock:
                raise self._motion_error(e) from e

    def _link_broken(self, e: Exception) -> bool:
        """A network failure: franky's NetworkException, or one of libfranka's socket layer
        (Poco's "Net Exception"), which reaches Python as a bare RuntimeError. A soak met
        it in a state read after a stalled control loop; every later read failed the same
        way until the link was made anew."""
        if isinstance(e, self._franky.NetworkException):
            return True
        return isinstance(e, RuntimeError) and str(e).startswith("Net Exception")

    def _affine(self, T_base_ee: np.ndarray):
        T = np.asarray(T_base_ee, dtype=np.float64)
        # A plan's poses are rounded to 1e-6 (an approved plan read back from its file):
        # rigid to that, and sent to the arm as the nearest exact rotation.
        if not is_rigid(T, atol=PLAN_POSE_ATOL):
            raise ValueError(f"T_base_ee is not a rigid 4x4 transform:\n{T}")
        return self._franky.Affine(nearest_rigid(T))

    def move(
        self, T_base_ee: np.ndarray, *, asynchronous: bool = False, dynamics: float = 1.0
    ) -> None:
        """Move the end effector to ``T_base_ee`` [4, 4] in a straight line.

        ``dynamics`` (0, 1] scales this motion on top of ``relative_dynamics_factor``.
        """
        if not 0 < dynamics <= 1:
            raise ValueError(f"dynamics must be in (0, 1], got {dynamics}")
        f = self._franky
        pose = self._affine(T_base_ee)
        self._run(
            lambda: f.CartesianMotion(
                f.CartesianState(f.RobotPose(pose)),
                f.ReferenceType.Absolute,
                f.RelativeDynamicsFactor(dynamics),
            ),
            asynchronous,
        )

    def move_joints(self, q: np.ndarray, *, asynchronous: bool = False) -> None:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be 7 finite joint angles [rad], got {q}")
        self._run(lambda: self._franky.JointMotion(q.tolist()), asynchronous)

    def _run(self, make_motion, asynchronous: bool) -> None:
        """Run ``make_motion()``; after a planner failure, a fresh one (franky runs a motion
        only once), up to ``config.planner_retries`` times (none when asynchronous)."""
        retries = 0 if asynchronous else self.config.planner_retries
        self._linked()
        # Cleared once per call, not per try: a stop() between tries must end the motion.
        self._stop_requested.clear()
        for attempt in range(retries + 1):
            motion = make_motion()
            try:
                with _scheduling_kept(self._enforce_rt):
                    self._robot.move(motion, asynchronous=asynchronous)
                return
            except Exception as e:
                error = self._motion_error(e, tries=attempt + 1)
                if error.kind != "planner" or not error.recovered or attempt == retries:
                    raise error from e
                if self._stop_requested.is_set():
                    raise self._stopped() from e

    def _stopped(self) -> MotionError:
        self._stop_requested.clear()
        return MotionError(f"motion on {self.config.hostname} stopped on request", "stopped", True)

    def _motion_error(self, e: Exception, *, tries: int = 1) -> MotionError:
        """Classify a failed motion and bring the arm back to a usable state."""
        host = self.config.hostname
        if self._link_broken(e):
            try:
                self.reconnect()
            except RuntimeError as again:
                return MotionError(
                    f"lost the connection to the FR3 at {host} ({e}); reconnecting failed: {again}",
                    "connection",
                    False,
                )
            return MotionError(
                f"lost the connection to the FR3 at {host} ({e}); reconnected", "connection", True
            )
        if self._stop_requested.is_set():
            return self._stopped()
        kind, what = "reflex", str(e)
        if "Motion planner failed" in what:
            kind = "planner"
            what += f" on all {tries} tries" if tries > 1 else ""
        # A reflex leaves the robot in an error state; clear it so the next command works.
        try:
            self._robot.recover_from_errors()
        except Exception as again:
            return MotionError(
                f"motion failed on {host}: {what}; error recovery failed: {again}", kind, False
            )
        return MotionError(f"motion failed on {host}: {what}; errors cleared", kind, True)

    def join(self) -> None:
        """Wait for an asynchronous motion to finish; raises :class:`MotionError` if it failed."""
        try:
            self._robot.join_motion()
        except Exception as e:
            raise self._motion_error(e) from e

    def grasp(self, width_m: float, force_n: float | None = None) -> bool:
        cfg = self.config
        self._linked()
        try:
            return bool(
                self._gripper.grasp(
                    width_m,
                    cfg.gripper_speed_mps,
                    cfg.grasp_force_n if force_n is None else force_n,
                    epsilon_outer=cfg.grasp_epsilon_outer_m,
                    epsilon_inner=cfg.grasp_epsilon_inner_m,
                )
            )
        except self._franky.CommandException as e:
            raise self._gripper_error("grasp", e) from e
        except Exception as e:
            if not self._link_broken(e):
                raise
            raise self._motion_error(e) from e

    def _gripper_error(self, what: str, e: Exception) -> MotionError:
        return MotionError(f"gripper {what} failed on {self.config.hostname}: {e}", "gripper", True)

    def open(self, width_m: float = 0.08) -> None:
        self._linked()
        try:
            self._gripper.move(width_m, self.config.gripper_speed_mps)
        except self._franky.CommandException as e:
            raise self._gripper_error("move", e) from e
        except Exception as e:
            if not self._link_broken(e):
                raise
            raise self._motion_error(e) from e

    def stop(self) -> None:
        """Stop the running motion (safe from another thread); the arm holds where it is."""
        self._stop_requested.set()
        robot = self._robot
        if robot is None:  # the link is down: nothing moves, and nothing to stop
            return
        # Nothing is moving over a dead link; the motion's own error reports the loss.
        with contextlib.suppress(self._franky.NetworkException):
            robot.stop()
