"""Running an approved plan on the FR3 (a real one, or franky-sim) and judging the grasp.

Order of business, each a hard gate: the approval (``robot_io.approval``), then the
workspace / joint-limit / reachability checks (``robot_io.reach``), and only then motion.
A reflex or a connection loss in the middle of a motion is reported in the result and the
robot is left usable (``FrankyRobot`` clears the error or reconnects); the program goes on.

Success of a grasp: the gripper closed on something (the fingers stopped
at least ``blocked_margin_m`` short of the commanded width, and still there after the hold)
and, when the
caller can see the object (the simulator's ground truth), the object rose at least
``min_lift_m`` and stayed up for the whole hold: the paper's criterion (≥ 5 cm, ≥ 3 s).
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from robot_io.approval import ApprovalGate
from robot_io.franky_robot import FrankyRobot, MotionError
from robot_io.plans import Close, Move, MoveJoints, Open, Plan, Wait
from robot_io.progress import ProgressFn, no_progress
from robot_io.reach import ReachChecker

_CARRIES = ("place", "reset")  # plans that start with the object in the hand


@dataclass(frozen=True)
class ExecuteConfig:
    """How an executed plan is judged."""

    # Closing commands a width narrower than the object; fingers that stopped at least this
    # short of it were stopped by something between them.
    blocked_margin_m: float = 0.003  # [m]
    # Held width within this of the proposal's width counts as "as proposed" (reported in
    # ``ExecutionResult.width_matches``, not a failure) [m]
    width_tolerance_m: float = 0.015
    min_lift_m: float = 0.05  # object must rise this much to count as lifted (paper: 5 cm) [m]
    min_hold_s: float = 3.0  # and stay up this long (paper: 3 s) [s]
    # A close must find the hand this near the move before it: fingers closed short of the
    # grasp pinch something else, or nothing. A free approach settles within 0.3 mm (3.7 mm
    # after a 0.05 s settle); one landed on a cabinet's top stood 18 mm short [m].
    arrive_tolerance_m: float = 0.006


@dataclass
class ExecutionResult:
    """What happened; ``ok`` is the success criterion, ``reason`` says why not."""

    ok: bool
    kind: str  # plan kind
    target: str
    approval: str  # the token that let it run
    steps_done: int = 0  # steps that completed
    failed_step: str | None = None  # label of the step that failed
    reason: str | None = None
    # "reflex" | "planner" | "connection" | "stopped" | "grasp" | "drop" | "blocked"
    error_kind: str | None = None
    recovered: bool = True  # the arm is usable after the failure
    gripper_width_m: float | None = None  # width after closing [m]
    closed_to_m: float | None = None  # width the close step commanded [m]
    width_matches: bool | None = None  # held width within tolerance of the proposal's
    lift_m: float | None = None  # object rise at the start of the hold (simulation) [m]
    held_lift_m: float | None = None  # object rise at the end of the hold (simulation) [m]
    held_s: float = 0.0  # time the object was held up [s]
    seconds: float = 0.0  # wall time of the execution [s]
    log: list[str] = field(default_factory=list)  # one line per step

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("gripper_width_m", "lift_m", "held_lift_m", "held_s", "seconds"):
            if d[k] is not None:
                d[k] = round(float(d[k]), 4)
        return d


class Executor:
    """Runs plans on one robot, behind one approval gate and one reach checker.

    ``object_pose(name) -> T_world_obj`` is optional ground truth (the simulator's); with it
    a grasp is also judged by how far the object rose. ``sleep`` waits in the robot's clock
    (``SimWorld.wait_sim`` for the simulator, wall time otherwise).
    """

    def __init__(
        self,
        robot: FrankyRobot,
        gate: ApprovalGate,
        reach: ReachChecker | None = None,
        *,
        config: ExecuteConfig = ExecuteConfig(),
        object_pose: Callable[[str], np.ndarray] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        progress: ProgressFn = no_progress,
    ):
        self.robot = robot
        self.gate = gate
        self.reach = reach if reach is not None else ReachChecker()
        self.config = config
        self._object_pose = object_pose
        self._sleep = sleep
        self._progress = progress
        self._abort = threading.Event()

    def abort(self) -> None:
        """Stop the plan now (from any thread): the running motion stops, no step follows."""
        self._abort.set()
        self.robot.stop()

    def check(self, plan: Plan, token: str | None) -> str:
        """Approval and reachability, without moving; returns the approval token.

        Raises ``ApprovalError`` or ``PlanRefusedError`` with a message saying why.
        """
        approval = self.gate.check(plan, token)
        state = self.robot.state()
        self.reach.check_plan(plan, state.q, state.T_base_ee)
        return approval.token

    def _height(self, name: str) -> float | None:
        if self._object_pose is None or not name:
            return None
        return float(self._object_pose(name)[2, 3])

    def execute(
        self,
        plan: Plan,
        token: str | None,
        on_step: Callable[[int, Any], None] | None = None,
    ) -> ExecutionResult:
        """Run ``plan`` if ``token`` approves it and every move is reachable;
        ``on_step(i, step)`` is told each step that finished (the scene follows the hand).

        Refusals (no or stale approval, out of the workspace, unreachable) raise before any
        motion. Failures during the run (reflex, connection loss, stop, empty grasp) come
        back as a result with ``ok=False``.
        """
        t0 = time.perf_counter()
        approved = self.check(plan, token)
        self._abort.clear()
        res = ExecutionResult(ok=False, kind=plan.kind, target=plan.target, approval=approved)
        z0 = self._height(plan.target)
        expected_width = None
        last_move: Move | None = None
        opened = False  # a carry's hand has let go (until then it holds the object)
        n = len(plan.steps)
        for i, step in enumerate(plan.steps):
            if self._abort.is_set():
                res.reason, res.error_kind, res.failed_step = "aborted", "stopped", step.label
                break
            if self._report(i, n, res, step.label):
                break
            try:
                failure = self._step(step, res, z0, last_move)
            except MotionError as e:
                res.reason, res.error_kind, res.recovered = str(e), e.kind, e.recovered
                res.failed_step = step.label
                res.log.append(f"{step.label}: {e.kind}: {e}")
                break
            if isinstance(step, Close):
                expected_width = step.expected_width_m
            if isinstance(step, Move):
                last_move = step
                if failure is None and plan.kind in _CARRIES and not opened:
                    failure = self._dropped_on_the_way(step)
            opened = opened or isinstance(step, Open)
            if failure is not None:
                res.error_kind, res.reason = failure
                res.failed_step = step.label
                res.log.append(f"{step.label}: {res.reason}")
                if res.error_kind == "blocked":
                    self._back_off(plan.steps[:i], last_move, res)
                break
            res.steps_done = i + 1
            if on_step is not None:
                on_step(i, step)
        else:
            res.ok = self._judge(plan, res, expected_width)
        with contextlib.suppress(Exception):  # a cancel after the last step: nothing to stop
            self._progress("execute", res.steps_done, n)
        res.seconds = time.perf_counter() - t0
        return res

    def _dropped_on_the_way(self, move: Move) -> tuple[str, str] | None:
        """A carry's hand that closed on nothing: the fingers (a grasp closes them to 0 mm
        onto the object) shut within ``blocked_margin_m``. Found, the carry stops there:
        the rest would put down and let go of nothing."""
        w = self.robot.state().gripper_width_m
        if w < self.config.blocked_margin_m:
            return "drop", (
                f"the object slipped out of the hand on the way (width {w * 1000:.1f} mm after "
                f"{move.label}); nothing was put down"
            )
        return None

    def _back_off(self, before: list, blocked: Move, res: ExecutionResult) -> None:
        """Retrace the approved path to the pose before the ``blocked`` move (the pre-grasp),
        so the open hand does not rest on what stopped it."""
        back = next((s for s in reversed(before) if isinstance(s, Move) and s is not blocked), None)
        if back is None:
            return
        try:
            self.robot.move(back.T_base_ee, dynamics=back.dynamics)
            res.log.append(f"{back.label}: backed off to it")
        except MotionError as e:
            res.recovered = e.recovered
            res.log.append(f"{back.label}: backing off failed: {e.kind}: {e}")

    def _report(self, done: int, n: int, res: ExecutionResult, label: str) -> bool:
        """Progress to the caller before step ``label``; a callback that raises is the caller
        cancelling: no step follows, and the result says how far the plan got (the engine
        derives the hand's state from it)."""
        try:
            self._progress("execute", done, n)
        except Exception as e:
            res.reason, res.error_kind, res.failed_step = f"cancelled: {e}", "stopped", label
            res.log.append(f"{label}: cancelled before it started")
            return True
        return False

    def _step(
        self, step, res: ExecutionResult, z0: float | None, last_move: Move | None
    ) -> tuple[str, str] | None:
        """Run one step; a ``(kind, reason)`` pair when it failed without an exception.
        ``last_move``: the move before this step, where a close must find the hand."""
        robot, cfg = self.robot, self.config
        if isinstance(step, Move):
            robot.move(step.T_base_ee, dynamics=step.dynamics)
            res.log.append(f"{step.label}: reached")
        elif isinstance(step, MoveJoints):
            robot.move_joints(step.q_rad)
            res.log.append(f"{step.label}: reached the joints")
        elif isinstance(step, Open):
            robot.open(step.width_m)
            res.log.append(f"{step.label}: opened to {step.width_m * 1000:.0f} mm")
        elif isinstance(step, Close):
            if last_move is not None:
                # The pose of the measured joints: franky-sim 1.0.4 reports the desired
                # pose as O_T_EE (its FK result is aliased), the hand's true one only in q.
                T = self.reach.fk(robot.state().q)
                off = float(np.linalg.norm(T[:3, 3] - last_move.T_base_ee[:3, 3]))
                res.log.append(f"{last_move.label}: the hand is {off * 1000:.1f} mm from it")
                if off > cfg.arrive_tolerance_m:
                    return "blocked", (
                        f"the hand stopped {off * 1000:.1f} mm from the planned grasp "
                        f"(allowed {cfg.arrive_tolerance_m * 1000:.0f} mm): something is in "
                        "the way; the gripper was not closed"
                    )
            robot.grasp(step.width_m, step.force_n)
            w = robot.state().gripper_width_m
            res.gripper_width_m = w
            res.log.append(f"{step.label}: closed to {w * 1000:.1f} mm")
            res.closed_to_m = step.width_m
            if w < step.width_m + cfg.blocked_margin_m:
                return "grasp", (
                    f"the gripper closed on nothing (fingers reached {w * 1000:.1f} mm of the "
                    f"commanded {step.width_m * 1000:.1f} mm)"
                )
        elif isinstance(step, Wait):
            if not step.hold:
                self._sleep(step.duration_s)
                return None
            z_start = self._height(res.target)
            if z_start is not None and z0 is not None:
                res.lift_m = z_start - z0
            t = time.perf_counter()
            self._sleep(step.duration_s)
            w = robot.state().gripper_width_m
            z_end = self._height(res.target)
            if z_end is not None and z0 is not None:
                res.held_lift_m = z_end - z0
            res.held_s = step.duration_s if z_end is not None else time.perf_counter() - t
            res.log.append(f"{step.label}: held {step.duration_s:g} s at {w * 1000:.1f} mm")
            if res.closed_to_m is not None and w < res.closed_to_m + cfg.blocked_margin_m:
                res.held_s = 0.0
                return "drop", f"the object slipped out during the hold (width {w * 1000:.1f} mm)"
        return None

    def _judge(self, plan: Plan, res: ExecutionResult, expected_width: float | None) -> bool:
        cfg = self.config
        if plan.kind != "grasp":
            return True
        w = res.gripper_width_m
        if w is not None and expected_width is not None:
            # Not a failure by itself: the fingers close until blocked, and a held object
            # can be narrower than the proposal's estimate (a mug wall under a floater).
            res.width_matches = abs(w - expected_width) <= cfg.width_tolerance_m
            if not res.width_matches:
                res.log.append(
                    f"note: held width {w * 1000:.1f} mm differs from the proposal's "
                    f"{expected_width * 1000:.1f} mm"
                )
        if res.lift_m is not None and res.held_lift_m is not None:
            low = min(res.lift_m, res.held_lift_m)
            if low < cfg.min_lift_m:
                res.error_kind = "drop"
                res.reason = (
                    f"the object rose only {low * 100:.1f} cm (needs {cfg.min_lift_m * 100:g} cm)"
                )
                return False
            if res.held_s < cfg.min_hold_s:
                res.error_kind = "drop"
                res.reason = f"held {res.held_s:.1f} s (needs {cfg.min_hold_s:g} s)"
                return False
        return True
