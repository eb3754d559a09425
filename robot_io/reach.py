"""Checks before anything moves: workspace box, joint limits and reachability of a plan.

Reachability is inverse kinematics with pinocchio on franky-sim's FR3 model
(``fr3_clean.urdf``, the model the simulated arm runs on; the real FR3's kinematics are the
same) along every straight-line move of a plan, seeded from the arm's current joints, so a
pose that needs the elbow to flip half-way, or a joint past its limit, is caught before the
first motion rather than as a reflex in the middle of one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_io.plans import Move, MoveJoints, Plan

# franky's default end effector for the Franka Hand: the TCP (between the fingertips) is
# 0.1034 m along the flange z axis and turned -45° about it (F_T_EE).
FLANGE_TO_EE_M = 0.1034
FLANGE_TO_EE_YAW_RAD = -math.pi / 4


def default_urdf() -> Path:
    """franky-sim's FR3 URDF (arm only, flange frame ``link8``)."""
    import franky_sim

    return Path(franky_sim.__file__).parent / "assets" / "fr3_clean.urdf"


def T_flange_ee() -> np.ndarray:
    c, s = math.cos(FLANGE_TO_EE_YAW_RAD), math.sin(FLANGE_TO_EE_YAW_RAD)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[2, 3] = FLANGE_TO_EE_M
    return T


class PlanRefusedError(ValueError):
    """A plan that must not run: out of the workspace, past a joint limit or out of reach.
    ``kind`` says which (one of :data:`REFUSAL_KINDS`), for counting refusals."""

    def __init__(self, message: str, kind: str = "refused") -> None:
        super().__init__(message)
        self.kind = kind


# What each kind of refusal means, in the operator's words (a plural subject before it).
REFUSAL_KINDS = {
    "workspace": "go outside the arm's workspace box (ReachConfig.workspace)",
    "no_solution": "have no joint solution within the FR3's joint limits",
    "flip": "would flip the arm's elbow or wrist on a straight move",
    "joint_limit": "would set a joint past its limit",
    "refused": "are refused",
}


@dataclass(frozen=True)
class WorkspaceBox:
    """Where the EE (TCP) may go, an axis-aligned box in the robot base frame [m]."""

    min_m: tuple[float, float, float] = (0.15, -0.55, -0.005)  # z: just below the table top
    max_m: tuple[float, float, float] = (0.80, 0.55, 0.75)  # x: a comfortable FR3 reach

    def contains(self, p_base: np.ndarray) -> bool:
        p = np.asarray(p_base, dtype=np.float64)
        return bool(np.all(p >= self.min_m) and np.all(p <= self.max_m))


@dataclass(frozen=True)
class ReachConfig:
    """Checks run on every plan before it is executed."""

    workspace: WorkspaceBox = WorkspaceBox()  # EE box in the base frame
    joint_margin_rad: float = 0.05  # stay this far inside every joint limit [rad]
    step_m: float = 0.01  # IK sample spacing along a straight move [m]
    step_rad: float = 0.05  # ... and in rotation [rad]
    max_joint_jump_rad: float = 0.35  # largest joint change between samples (else: a flip)
    tolerance_m: float = 5e-4  # IK position tolerance [m]
    tolerance_rad: float = 5e-3  # IK orientation tolerance [rad]
    iterations: int = 100  # IK iterations per sample
    urdf: str | None = None  # None: franky-sim's fr3_clean.urdf


@dataclass(frozen=True)
class ReachReport:
    q_path: np.ndarray  # [K, 7] joints at every IK sample (the last is the plan's end)
    min_margin_rad: float  # smallest distance to any joint limit along the plan [rad]
    samples: int
    # Index into q_path of each motion's (Move, MoveJoints) last sample, in plan order
    motion_ends: tuple[int, ...] = ()


class ReachChecker:
    """Inverse kinematics and plan checks for the FR3 (pinocchio)."""

    def __init__(self, config: ReachConfig = ReachConfig()):
        import pinocchio as pin

        self.config = config
        self._pin = pin
        path = Path(config.urdf) if config.urdf else default_urdf()
        if not path.is_file():
            raise FileNotFoundError(f"FR3 URDF not found at {path}")
        self.model = pin.buildModelFromUrdf(str(path))
        self.data = self.model.createData()
        self._flange = self.model.getFrameId("link8")
        if self._flange >= len(self.model.frames):
            raise ValueError(f"{path} has no flange frame 'link8'")
        self._T_flange_ee = pin.SE3(T_flange_ee())
        self.lower = np.array(self.model.lowerPositionLimit[:7])
        self.upper = np.array(self.model.upperPositionLimit[:7])

    # ------------------------------------------------------------------ kinematics
    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_base_ee`` [4, 4] of joints ``q`` [7]."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=np.float64))
        return (self.data.oMf[self._flange] * self._T_flange_ee).homogeneous

    def ik(self, T_base_ee: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        """Joints [7] within the limits (less the margin) that reach ``T_base_ee``, or None.

        Damped least squares from ``q_seed``; a small pull towards the seed in the null space
        keeps the redundant elbow where it was, as franky's own IK does.
        """
        pin, cfg = self._pin, self.config
        target = pin.SE3(np.asarray(T_base_ee, dtype=np.float64))
        lo, hi = self.lower + cfg.joint_margin_rad, self.upper - cfg.joint_margin_rad
        q0 = np.clip(np.asarray(q_seed, dtype=np.float64), lo, hi)
        q = q0.copy()
        for _ in range(cfg.iterations):
            pin.framesForwardKinematics(self.model, self.data, q)
            current = self.data.oMf[self._flange] * self._T_flange_ee
            err = pin.log6(current.inverse() * target).vector
            if (
                np.linalg.norm(err[:3]) < cfg.tolerance_m
                and np.linalg.norm(err[3:]) < cfg.tolerance_rad
            ):
                return q
            J_flange = pin.computeFrameJacobian(
                self.model, self.data, q, self._flange, pin.ReferenceFrame.LOCAL
            )
            J = self._T_flange_ee.inverse().toActionMatrix() @ J_flange
            JJt = J @ J.T + 1e-4 * np.eye(6)
            J_pinv = J.T @ np.linalg.inv(JJt)
            dq = J_pinv @ err + (np.eye(7) - J_pinv @ J) @ (0.1 * (q0 - q))
            q = np.clip(q + dq, lo, hi)
        return None

    # ------------------------------------------------------------------ plan checks
    def check_plan(
        self, plan: Plan, q_start: np.ndarray, T_base_ee_start: np.ndarray | None = None
    ) -> ReachReport:
        """Raise :class:`PlanRefusedError` unless every move of ``plan`` stays in the workspace and
        is reachable from ``q_start`` [7] without passing a joint limit or flipping the arm."""
        cfg = self.config
        q = np.asarray(q_start, dtype=np.float64)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q_start must be 7 finite joint angles [rad], got {q_start!r}")
        box = cfg.workspace
        for i, m in enumerate(plan.moves):
            p = m.T_base_ee[:3, 3]
            if not box.contains(p):
                p_world = (plan.T_world_base @ m.T_base_ee)[:3, 3]
                raise PlanRefusedError(
                    f"{plan.kind} plan refused before any motion: move {i} ({m.label}) goes to "
                    f"{_fmt(p)} m in the base frame ({_fmt(p_world)} m in the world), outside "
                    f"the workspace box {_fmt(box.min_m)} .. {_fmt(box.max_m)} m",
                    kind="workspace",
                )
        T_prev = self.fk(q) if T_base_ee_start is None else np.asarray(T_base_ee_start)
        path, ends = [q], []
        margin = float(np.min(np.minimum(q - self.lower, self.upper - q)))
        motions = [s for s in plan.steps if isinstance(s, Move | MoveJoints)]
        for i, m in enumerate(motions):
            if isinstance(m, MoveJoints):
                samples = self._joint_path(plan, i, m, q)
            else:
                samples = self._cartesian_path(plan, i, m, T_prev, q)
            for q_new in samples:
                q = q_new
                path.append(q)
                margin = min(margin, float(np.min(np.minimum(q - self.lower, self.upper - q))))
            ends.append(len(path) - 1)
            T_prev = self.fk(q) if isinstance(m, MoveJoints) else m.T_base_ee
        return ReachReport(np.stack(path), margin, len(path), tuple(ends))

    def _cartesian_path(self, plan: Plan, i: int, m: Move, T_prev: np.ndarray, q: np.ndarray):
        """Joints along the straight move ``m`` from ``T_prev``, seeded from ``q``."""
        cfg = self.config
        for T in _interpolate(T_prev, m.T_base_ee, cfg.step_m, cfg.step_rad):
            q_new = self.ik(T, q)
            if q_new is None:
                raise PlanRefusedError(
                    f"{plan.kind} plan refused before any motion: move {i} ({m.label}) to "
                    f"{_fmt(m.T_base_ee[:3, 3])} m (base) is out of reach: no joint "
                    f"solution within the FR3's limits (less {cfg.joint_margin_rad:g} rad) "
                    f"near {_fmt(T[:3, 3])} m",
                    kind="no_solution",
                )
            jump = float(np.max(np.abs(q_new - q)))
            if jump > cfg.max_joint_jump_rad:
                raise PlanRefusedError(
                    f"{plan.kind} plan refused before any motion: move {i} ({m.label}) "
                    f"needs a joint to jump {jump:.2f} rad near {_fmt(T[:3, 3])} m (base): "
                    "the arm would flip its elbow or wrist on a straight line",
                    kind="flip",
                )
            q = q_new
            yield q

    def _joint_path(self, plan: Plan, i: int, m: MoveJoints, q: np.ndarray):
        """Joints along the joint-space move ``m`` from ``q``: its target within the limits
        (less the margin), and the EE inside the workspace box all along."""
        cfg = self.config
        target = np.asarray(m.q_rad, dtype=np.float64)
        lo, hi = self.lower + cfg.joint_margin_rad, self.upper - cfg.joint_margin_rad
        bad = np.flatnonzero((target < lo) | (target > hi))
        if bad.size:
            j = int(bad[0])
            raise PlanRefusedError(
                f"{plan.kind} plan refused before any motion: move {i} ({m.label}) sets joint "
                f"{j + 1} to {target[j]:+.3f} rad, outside the FR3's limits "
                f"{self.lower[j]:+.3f} .. {self.upper[j]:+.3f} rad (less {cfg.joint_margin_rad:g})",
                kind="joint_limit",
            )
        n = max(1, math.ceil(float(np.max(np.abs(target - q))) / cfg.step_rad))
        for t in np.linspace(0, 1, n + 1)[1:]:
            q_t = (1 - t) * q + t * target
            p = self.fk(q_t)[:3, 3]
            if not cfg.workspace.contains(p):
                raise PlanRefusedError(
                    f"{plan.kind} plan refused before any motion: move {i} ({m.label}) passes "
                    f"{_fmt(p)} m (base), outside the workspace box {_fmt(cfg.workspace.min_m)} "
                    f".. {_fmt(cfg.workspace.max_m)} m",
                    kind="workspace",
                )
            yield q_t


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(x):+.3f}" for x in v) + ")"


def _interpolate(T0: np.ndarray, T1: np.ndarray, step_m: float, step_rad: float):
    """Poses from just after ``T0`` to ``T1`` [4, 4] along the straight line (slerp)."""
    from scipy.spatial.transform import Rotation, Slerp

    d = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    r = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    ang = float((r[0].inv() * r[1]).magnitude())
    n = max(1, math.ceil(max(d / step_m, ang / step_rad)))
    slerp = Slerp([0.0, 1.0], r)
    for t in np.linspace(0, 1, n + 1)[1:]:
        T = np.eye(4)
        T[:3, :3] = slerp([t]).as_matrix()[0]
        T[:3, 3] = (1 - t) * T0[:3, 3] + t * T1[:3, 3]
        yield T


__all__ = [
    "Move",
    "PlanRefusedError",
    "ReachChecker",
    "ReachConfig",
    "ReachReport",
    "WorkspaceBox",
    "default_urdf",
]


# A parallel-jaw grasp turned 180° about its approach axis closes on the same contacts.
_TWIN = np.diag([-1.0, -1.0, 1.0, 1.0])


def grasp_twin(T_world_grasp: np.ndarray) -> np.ndarray:  # [4, 4] -> [4, 4]
    """The same grasp with the hand turned 180° about its approach (fingers swapped)."""
    return np.asarray(T_world_grasp, dtype=np.float64) @ _TWIN


def reachable_plan(
    checker: ReachChecker,
    make_plan: Callable[[np.ndarray], Plan],  # T_world_grasp [4, 4] -> Plan
    T_world_grasp: np.ndarray,  # [4, 4]
    q_start: np.ndarray,  # [7]
    T_base_ee_start: np.ndarray | None = None,  # [4, 4]
) -> tuple[Plan, np.ndarray]:  # the plan and the grasp pose it uses [4, 4]
    """The plan of ``T_world_grasp`` or, when the arm cannot follow it, of its 180° twin
    (a wrist at its joint limit often reaches the twin); raises the first refusal if neither.
    """
    first: PlanRefusedError | None = None
    for T in (T_world_grasp, grasp_twin(T_world_grasp)):
        plan = make_plan(T)
        try:
            checker.check_plan(plan, q_start, T_base_ee_start)
            return plan, T
        except PlanRefusedError as e:
            first = first or e
    assert first is not None
    raise first
