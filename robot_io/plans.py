"""Plans: what the arm will do, as value objects that a backend executes.

A :class:`Plan` is a tuple of steps (Cartesian moves, gripper commands, waits) in the robot's
base frame, plus what it is for. Building a plan moves nothing; ``robot_io.execute`` runs an
approved one. Its :meth:`Plan.content_hash` covers every number the robot would see, so an
approval of one plan cannot be spent on another (``robot_io.approval``).

Frames: ``T_world_grasp`` is the grasp (TCP) frame of ``grasp.gripper`` (z = approach, from
palm to fingertips; y = closing axis; origin between the pads), which is also franky's EE
frame, so ``T_base_ee = inv(T_world_base) @ T_world_grasp``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robot_io.geometry import PLAN_POSE_ATOL, is_rigid


@dataclass(frozen=True)
class PlanConfig:
    """How grasp plans are laid out; defaults follow the paper's demos on the FR3."""

    pre_grasp_m: float = 0.10  # pre-grasp pose this far back along the approach axis [m]
    lift_m: float = 0.10  # lift straight up (world +z) after closing [m]
    hold_s: float = 3.0  # hold the lifted object this long: the paper's success test [s]
    settle_s: float = 0.4  # wait at the grasp pose before closing, for the arm to settle [s]
    grasp_force_n: float = 40.0  # gripper force while closing [N]
    # Command this much narrower than the grasp width. The default closes fully: the fingers
    # stop where they are blocked, so a width estimated a few mm too wide (Gaussian blur, a
    # floater on one side) still closes on the object instead of stopping in the air. [m]
    close_margin_m: float = 0.08
    open_width_m: float = 0.08  # opening before the approach and on release [m]
    # Per-move dynamics factors, multiplied with RobotConfig.relative_dynamics_factor: slow
    # near the object so the fingers do not knock it before they close.
    approach_dynamics: float = 0.5  # approach, lift, place and pull moves (0, 1]
    transit_dynamics: float = 1.0  # free-space moves (0, 1]
    # Carrying an object to where it is put down: a handle held in a pinch is a pivot, and
    # the mug swings about it when the hand accelerates hard (0, 1]
    carry_dynamics: float = 0.3
    place_clearance_m: float = 0.01  # release this far above the place pose [m]
    retreat_m: float = 0.10  # after releasing, back off this far along -approach [m]
    # ... after letting go of a pulled drawer handle: the hand stands low in front of the
    # drawer, and a pull of 18 cm then 10 cm back took it 17.5 cm from the base, where the
    # simulated arm's motion never finished (the chain on seed 10); 5 cm clears the pads
    # (18.5 mm) off the bar [m]
    drawer_retreat_m: float = 0.05
    # Before the joint-space move home, rise straight up to at least this height in the base
    # frame, clear of what stands on the table [m].
    home_rise_base_z_m: float = 0.25
    # Closing a drawer pushes its handle with the fingers shut, from this far in front of
    # where the handle should be [m] (a pull can slip: the drawer opens less than asked) ...
    push_standoff_m: float = 0.05
    # ... to this far short of the grasp pose on the closed drawer's handle, where the
    # fingertips meet the closed front [m]
    push_stop_m: float = 0.015
    # Where the planner knows how far the handle's outer face lies beyond the grasp (a hand
    # built on the bar, grasp.bar), the push goes to the closed stop instead: the shut
    # fingertips are commanded this far past where they meet the closed handle's face as
    # its Gaussians show it, and the drawer's stop holds it there [m]. On seed 0 the
    # Gaussians of the bar's face and of the front lay 4-5 mm in front of the true surfaces,
    # so this presses ~3 mm past the true face; a push to push_stop_m left the drawer 1.3 cm
    # open in the task bench.
    push_press_m: float = 0.008

    def __post_init__(self) -> None:
        for name in ("approach_dynamics", "transit_dynamics", "carry_dynamics"):
            v = getattr(self, name)
            if not 0 < v <= 1:
                raise ValueError(f"PlanConfig.{name} must be in (0, 1], got {v}")
        for name in (
            "pre_grasp_m",
            "hold_s",
            "settle_s",
            "grasp_force_n",
            "retreat_m",
            "drawer_retreat_m",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"PlanConfig.{name} must be >= 0, got {getattr(self, name)}")


# ---------------------------------------------------------------------------------- steps
@dataclass(frozen=True)
class Move:
    """Straight-line Cartesian move of the EE to ``T_base_ee``."""

    label: str  # what the move is for ("pre-grasp", "approach", "lift", ...)
    T_base_ee: np.ndarray  # [4, 4]
    dynamics: float = 1.0  # (0, 1], multiplied with the robot's relative dynamics factor

    def to_dict(self) -> dict:
        return {
            "op": "move",
            "label": self.label,
            "T_base_ee": np.round(self.T_base_ee, 6).tolist(),
            "dynamics": round(float(self.dynamics), 6),
        }


@dataclass(frozen=True)
class Open:
    """Open the gripper to ``width_m``."""

    label: str
    width_m: float  # [m]

    def to_dict(self) -> dict:
        return {"op": "open", "label": self.label, "width_m": round(float(self.width_m), 6)}


@dataclass(frozen=True)
class Close:
    """Grasp: close to ``width_m`` with ``force_n``; success needs the object between."""

    label: str
    width_m: float  # commanded width [m] (narrower than the object, so force builds up)
    force_n: float  # [N]
    expected_width_m: float  # object width from the grasp proposal [m]

    def to_dict(self) -> dict:
        return {
            "op": "close",
            "label": self.label,
            "width_m": round(float(self.width_m), 6),
            "force_n": round(float(self.force_n), 6),
            "expected_width_m": round(float(self.expected_width_m), 6),
        }


@dataclass(frozen=True)
class Wait:
    """Stay still for ``duration_s``; ``hold`` marks the wait that tests the grasp."""

    label: str
    duration_s: float  # [s]
    hold: bool = False

    def to_dict(self) -> dict:
        return {
            "op": "wait",
            "label": self.label,
            "duration_s": round(float(self.duration_s), 6),
            "hold": self.hold,
        }


@dataclass(frozen=True)
class MoveJoints:
    """Joint-space move to ``q_rad`` [7] (e.g. the home pose)."""

    label: str
    q_rad: np.ndarray  # [7] joint angles [rad]

    def to_dict(self) -> dict:
        return {"op": "joints", "label": self.label, "q_rad": np.round(self.q_rad, 6).tolist()}


Step = Move | Open | Close | Wait | MoveJoints


# ---------------------------------------------------------------------------------- plans
@dataclass(frozen=True)
class Plan:
    """An ordered list of steps with what they are for; built by the functions below.

    ``kind`` is ``"grasp"``, ``"place"``, ``"reset"``, ``"drawer"``, ``"release"`` or
    ``"home"``; ``target`` names the
    object (or "" when unknown). ``T_world_base`` lets checks work in the world frame.
    """

    kind: str
    target: str
    steps: tuple[Step, ...]
    T_world_base: np.ndarray  # [4, 4]
    meta: dict[str, Any] = field(default_factory=dict)  # JSON-able extras (grasp score, ...)

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "target": self.target,
            "T_world_base": np.round(self.T_world_base, 6).tolist(),
            "steps": [s.to_dict() for s in self.steps],
            "meta": self.meta,
        }

    def content_hash(self) -> str:
        """SHA-256 of the plan's canonical JSON (numbers rounded to 1 µm / 1e-6)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def moves(self) -> tuple[Move, ...]:
        return tuple(s for s in self.steps if isinstance(s, Move))

    def describe(self) -> str:
        """A few human-readable lines: one per step, positions in the world frame [m]."""
        # The operator's words when they differ from the object's name (the query's text).
        query = self.meta.get("query") if isinstance(self.meta, dict) else None
        asked = query.get("object") if isinstance(query, dict) else None
        name = self.target or asked or self.meta.get("holding") or "?"
        if asked and self.target and asked != self.target:
            name = f"{asked} ({self.target})"
        what = "" if self.kind == "home" else f" for {name}"
        on = self.meta.get("place_on") if isinstance(self.meta, dict) else None
        if isinstance(on, str) and on:  # a place on another object: "mug on pan"
            what += f" on {on}"
        lines = [f"{self.kind} plan{what} ({len(self.steps)} steps)"]
        for i, s in enumerate(self.steps):
            if isinstance(s, Move):
                T = self.T_world_base @ s.T_base_ee
                p, a = T[:3, 3], T[:3, 2]
                lines.append(
                    f"  {i:2d} move   {s.label:<12} to {p[0]:+.3f},{p[1]:+.3f},{p[2]:+.3f} m "
                    f"approach {a[0]:+.2f},{a[1]:+.2f},{a[2]:+.2f} (dynamics {s.dynamics:g})"
                )
            elif isinstance(s, Close):
                lines.append(
                    f"  {i:2d} close  {s.label:<12} to {s.width_m * 1000:.1f} mm at "
                    f"{s.force_n:g} N (object {s.expected_width_m * 1000:.1f} mm)"
                )
            elif isinstance(s, Open):
                lines.append(f"  {i:2d} open   {s.label:<12} to {s.width_m * 1000:.1f} mm")
            elif isinstance(s, MoveJoints):
                q = ", ".join(f"{v:+.2f}" for v in s.q_rad)
                lines.append(f"  {i:2d} joints {s.label:<12} to ({q}) rad")
            else:
                lines.append(f"  {i:2d} wait   {s.label:<12} {s.duration_s:g} s")
        return "\n".join(lines)


# Back-compatible, descriptive name for the most common plan.
GraspPlan = Plan


def plan_from_dict(data: dict) -> Plan:
    """Rebuild a plan written by :meth:`Plan.to_dict` (e.g. a plan file a dry run saved)."""
    try:
        steps: list[Step] = []
        for i, s in enumerate(data["steps"]):
            op = s["op"]
            if op == "move":
                T = np.asarray(s["T_base_ee"], dtype=np.float64)
                if not is_rigid(T, atol=PLAN_POSE_ATOL):
                    raise ValueError(f"steps[{i}].T_base_ee is not a rigid 4x4 transform")
                steps.append(Move(s["label"], T, float(s["dynamics"])))
            elif op == "open":
                steps.append(Open(s["label"], float(s["width_m"])))
            elif op == "close":
                steps.append(
                    Close(
                        s["label"],
                        float(s["width_m"]),
                        float(s["force_n"]),
                        float(s["expected_width_m"]),
                    )
                )
            elif op == "wait":
                steps.append(Wait(s["label"], float(s["duration_s"]), bool(s.get("hold", False))))
            elif op == "joints":
                steps.append(MoveJoints(s["label"], _check_q(f"steps[{i}].q_rad", s["q_rad"])))
            else:
                raise ValueError(f"steps[{i}].op {op!r} is not move/open/close/wait/joints")
        return Plan(
            kind=str(data["kind"]),
            target=str(data.get("target", "")),
            steps=tuple(steps),
            T_world_base=np.asarray(data["T_world_base"], dtype=np.float64),
            meta=dict(data.get("meta", {})),
        )
    except KeyError as e:
        raise ValueError(f"plan is missing the field {e}") from None


def _check_pose(name: str, T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if not is_rigid(T, atol=PLAN_POSE_ATOL):
        raise ValueError(f"{name} is not a rigid 4x4 transform:\n{T}")
    return T


def _check_q(name: str, q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (7,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be 7 finite joint angles [rad], got {q.tolist()}")
    return q


def _unit(name: str, v) -> np.ndarray:
    n = np.asarray(v, dtype=np.float64)
    if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) < 1e-9:
        raise ValueError(f"{name} must be a non-zero 3-vector, got {v!r}")
    return n / np.linalg.norm(n)


def _offset(T: np.ndarray, d_world: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = T[:3, 3] + d_world
    return out


def _approach_steps(
    T_world_grasp: np.ndarray, width_m: float, T_base_world: np.ndarray, cfg: PlanConfig
) -> list[Step]:
    """Open, pre-grasp, approach, settle, close: the shared start of every plan."""
    a = T_world_grasp[:3, 2]
    pre = _offset(T_world_grasp, -a * cfg.pre_grasp_m)
    return [
        Open("open", cfg.open_width_m),
        Move("pre-grasp", T_base_world @ pre, cfg.transit_dynamics),
        Move("approach", T_base_world @ T_world_grasp, cfg.approach_dynamics),
        Wait("settle", cfg.settle_s),
        Close("close", max(0.0, width_m - cfg.close_margin_m), cfg.grasp_force_n, width_m),
    ]


def _release_steps(T_world_place: np.ndarray, T_base_world: np.ndarray, cfg: PlanConfig):
    """Descend to ``T_world_place`` from above, open, retreat along -approach."""
    up = np.array([0.0, 0.0, 1.0])
    above = _offset(T_world_place, up * max(cfg.lift_m, cfg.place_clearance_m))
    release = _offset(T_world_place, up * cfg.place_clearance_m)
    return [
        Move("above-place", T_base_world @ above, cfg.carry_dynamics),
        Move("place", T_base_world @ release, cfg.approach_dynamics),
        Wait("settle", cfg.settle_s),
        *_let_go_steps(release, T_base_world, cfg),
    ]


def _let_go_steps(
    T_world_ee: np.ndarray,
    T_base_world: np.ndarray,
    cfg: PlanConfig,
    retreat_m: float | None = None,
):
    """Open where the hand is (``T_world_ee``), back off ``retreat_m`` (None: the config's)
    along -approach."""
    back = _offset(
        T_world_ee, -T_world_ee[:3, 2] * (cfg.retreat_m if retreat_m is None else retreat_m)
    )
    return [
        Open("release", cfg.open_width_m),
        Move("retreat", T_base_world @ back, cfg.transit_dynamics),
    ]


def grasp_plan(
    T_world_grasp: np.ndarray,  # [4, 4] grasp (TCP) frame, z = approach
    width_m: float,  # object width between the contacts [m]
    T_world_base: np.ndarray,  # [4, 4]
    config: PlanConfig = PlanConfig(),
    *,
    target: str = "",
    meta: dict | None = None,
) -> Plan:
    """Pre-grasp (back along the approach), approach, close, lift ``lift_m``, hold ``hold_s``."""
    T_world_grasp = _check_pose("T_world_grasp", T_world_grasp)
    T_world_base = _check_pose("T_world_base", T_world_base)
    if not 0 <= width_m <= config.open_width_m:
        raise ValueError(f"width_m={width_m} must lie in [0, {config.open_width_m}] m")
    T_base_world = np.linalg.inv(T_world_base)
    lift = _offset(T_world_grasp, np.array([0.0, 0.0, config.lift_m]))
    steps = [
        *_approach_steps(T_world_grasp, width_m, T_base_world, config),
        Move("lift", T_base_world @ lift, config.approach_dynamics),
        Wait("hold", config.hold_s, hold=True),
    ]
    return Plan("grasp", target, tuple(steps), T_world_base, dict(meta or {}))


def place_plan(
    T_world_grasp: np.ndarray,  # [4, 4] where the object is grasped
    width_m: float,
    p_world_from: np.ndarray,  # [3] the object's position now
    p_world_to: np.ndarray,  # [3] where it should go (another object's position)
    T_world_base: np.ndarray,
    config: PlanConfig = PlanConfig(),
    *,
    target: str = "",
) -> Plan:
    """Grasp, lift, carry to ``p_world_to`` keeping the grasp's orientation, put down, release.

    The object's position moves by ``p_world_to - p_world_from`` in x and y; its height stays
    (it is put back on the same table), as in the paper's "put the mug on the plate" demo.
    """
    T_world_grasp = _check_pose("T_world_grasp", T_world_grasp)
    T_world_base = _check_pose("T_world_base", T_world_base)
    d = np.asarray(p_world_to, dtype=np.float64) - np.asarray(p_world_from, dtype=np.float64)
    if d.shape != (3,) or not np.all(np.isfinite(d)):
        raise ValueError("p_world_from and p_world_to must be finite 3-vectors [m]")
    d[2] = 0.0
    T_base_world = np.linalg.inv(T_world_base)
    lift = _offset(T_world_grasp, np.array([0.0, 0.0, config.lift_m]))
    steps = [
        *_approach_steps(T_world_grasp, width_m, T_base_world, config),
        Move("lift", T_base_world @ lift, config.approach_dynamics),
        *_release_steps(_offset(T_world_grasp, d), T_base_world, config),
    ]
    meta = {"p_world_to": np.round(p_world_to, 6).tolist()}
    return Plan("place", target, tuple(steps), T_world_base, meta)


def reset_plan(
    T_world_grasp: np.ndarray,  # [4, 4] grasp on the object where it is now
    width_m: float,
    T_world_obj_now: np.ndarray,  # [4, 4]
    T_world_obj_home: np.ndarray,  # [4, 4] where it was (e.g. before a perturbation)
    T_world_base: np.ndarray,
    config: PlanConfig = PlanConfig(),
    *,
    target: str = "",
) -> Plan:
    """Grasp the object, carry it back so that it lies at ``T_world_obj_home``, release.

    The hand moves with the object: the grasp in the object's frame stays fixed, so the
    release pose is ``T_world_obj_home @ inv(T_world_obj_now) @ T_world_grasp``.
    """
    T_world_grasp = _check_pose("T_world_grasp", T_world_grasp)
    now = _check_pose("T_world_obj_now", T_world_obj_now)
    home = _check_pose("T_world_obj_home", T_world_obj_home)
    T_world_base = _check_pose("T_world_base", T_world_base)
    T_base_world = np.linalg.inv(T_world_base)
    T_world_release = home @ np.linalg.inv(now) @ T_world_grasp
    lift = _offset(T_world_grasp, np.array([0.0, 0.0, config.lift_m]))
    steps = [
        *_approach_steps(T_world_grasp, width_m, T_base_world, config),
        Move("lift", T_base_world @ lift, config.approach_dynamics),
        *_release_steps(T_world_release, T_base_world, config),
    ]
    return Plan("reset", target, tuple(steps), T_world_base, {})


def drawer_plan(
    T_world_grasp: np.ndarray,  # [4, 4] grasp on the drawer handle
    width_m: float,
    n_world: np.ndarray,  # [3] handle normal, pointing out of the drawer front
    distance_m: float,  # > 0 pulls (along +n), < 0 pushes [m]
    T_world_base: np.ndarray,
    config: PlanConfig = PlanConfig(),
    *,
    target: str = "",
    meta: dict | None = None,
) -> Plan:
    """Grasp the handle, pull (or push) it ``distance_m`` along its normal, release, back off;
    ``meta`` is added to the plan's (what the planner knew of the handle)."""
    T_world_grasp = _check_pose("T_world_grasp", T_world_grasp)
    T_world_base = _check_pose("T_world_base", T_world_base)
    n = _unit("n_world", n_world)
    T_base_world = np.linalg.inv(T_world_base)
    moved = _offset(T_world_grasp, n * distance_m)
    steps = [
        *_approach_steps(T_world_grasp, width_m, T_base_world, config),
        Move("pull" if distance_m >= 0 else "push", T_base_world @ moved, config.approach_dynamics),
        *_let_go_steps(moved, T_base_world, config, config.drawer_retreat_m),
    ]
    meta = {
        **(meta or {}),
        "n_world": np.round(n, 6).tolist(),
        "distance_m": round(float(distance_m), 6),
    }
    return Plan("drawer", target, tuple(steps), T_world_base, meta)


def carry_plan(
    T_world_release: np.ndarray,  # [4, 4] hand pose at which the held object stands where asked
    T_world_base: np.ndarray,
    config: PlanConfig = PlanConfig(),
    *,
    kind: str = "place",
    target: str = "",
    meta: dict | None = None,
) -> Plan:
    """For an object already in the hand: carry it above ``T_world_release``, put it down,
    release, retreat along -approach (``kind`` "place", or "reset" to put it back)."""
    T_world_release = _check_pose("T_world_release", T_world_release)
    T_world_base = _check_pose("T_world_base", T_world_base)
    steps = _release_steps(T_world_release, np.linalg.inv(T_world_base), config)
    return Plan(kind, target, tuple(steps), T_world_base, dict(meta or {}))


def release_plan(
    T_world_ee: np.ndarray,  # [4, 4] where the hand is when it opens
    T_world_base: np.ndarray,
    config: PlanConfig = PlanConfig(),
    *,
    target: str = "",
) -> Plan:
    """Open the gripper where the hand is, then back off ``retreat_m`` along -approach."""
    T_world_base = _check_pose("T_world_base", T_world_base)
    steps = _let_go_steps(
        _check_pose("T_world_ee", T_world_ee), np.linalg.inv(T_world_base), config
    )
    return Plan("release", target, tuple(steps), T_world_base, {})


def home_plan(
    T_world_ee: np.ndarray,  # [4, 4] where the hand starts
    q_home_rad: np.ndarray,  # [7] the home joints [rad]
    T_world_base: np.ndarray,
    config: PlanConfig = PlanConfig(),
) -> Plan:
    """Rise straight up to ``home_rise_base_z_m`` (base frame) if lower, then a joint-space
    move to ``q_home_rad``. The gripper stays as it is."""
    T_world_ee = _check_pose("T_world_ee", T_world_ee)
    T_world_base = _check_pose("T_world_base", T_world_base)
    q = _check_q("q_home_rad", q_home_rad)
    T_base_ee = np.linalg.inv(T_world_base) @ T_world_ee
    steps: list[Step] = []
    if T_base_ee[2, 3] < config.home_rise_base_z_m:
        up = T_base_ee.copy()
        up[2, 3] = config.home_rise_base_z_m
        steps.append(Move("rise", up, config.transit_dynamics))
    steps.append(MoveJoints("home", q))
    return Plan("home", "", tuple(steps), T_world_base, {})


def push_plan(
    T_world_grasp: np.ndarray,  # [4, 4] grasp on the handle of the closed drawer
    n_world: np.ndarray,  # [3] handle normal, pointing out of the drawer front
    opening_m: float,  # how far the drawer is believed open [m]
    T_world_base: np.ndarray,
    config: PlanConfig = PlanConfig(),
    *,
    target: str = "",
    stop_m: float | None = None,
) -> Plan:
    """Close a drawer without grasping it: shut the fingers, stand off in front of the
    handle, push along -n until the hand is ``stop_m`` (None: ``config.push_stop_m``) out
    from the grasp pose on the closed handle, back off."""
    T_world_grasp = _check_pose("T_world_grasp", T_world_grasp)
    T_world_base = _check_pose("T_world_base", T_world_base)
    n = _unit("n_world", n_world)
    if not opening_m > 0:
        raise ValueError(f"opening_m={opening_m} must be > 0 (the drawer is closed)")
    T_base_world = np.linalg.inv(T_world_base)
    front = _offset(T_world_grasp, n * (opening_m + config.push_standoff_m))
    stop = config.push_stop_m if stop_m is None else float(stop_m)
    if not np.isfinite(stop):
        raise ValueError(f"stop_m={stop_m} must be finite")
    shut = _offset(T_world_grasp, n * stop)
    back = _offset(shut, n * config.retreat_m)
    steps = (
        Open("shut fingers", 0.0),
        Move("pre-push", T_base_world @ front, config.transit_dynamics),
        Move("push", T_base_world @ shut, config.approach_dynamics),
        # The arm trails its moving target by ~7 mm in franky-sim (the drawer was left at the
        # trail, 6 mm open, on seed 0): held at the end, it gets there.
        Wait("settle", config.settle_s),
        # The shut fingertips meet where they press the bar: pressed, the bar can wedge
        # between them, and they pinch it as the press eases; opened, they let it go
        # before the retreat (one that did not dragged the drawer 2.7 cm open again).
        Open("let go", config.open_width_m),
        Move("retreat", T_base_world @ back, config.transit_dynamics),
    )
    meta = {
        "n_world": np.round(n, 6).tolist(),
        "distance_m": -round(float(opening_m), 6),
        "stop_m": round(stop, 6),
    }
    return Plan("drawer", target, steps, T_world_base, meta)
