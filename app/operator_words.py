"""What the operator's page says, in the operator's words: a plan's goal, its length and
duration, its steps laid out to wrap in the panel, and the verbs' names and failures
without the program's names (no exception classes, no verb identifiers)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

# The verbs as the operator reads them (the status line's "Querying…", "Query failed: …").
VERB_WORDS = {
    "scan": ("Scan", "Scanning"),
    "build": ("Build", "Building the Gaussians"),
    "query": ("Query", "Querying"),
    "propose_objects": ("Object proposals", "Looking for objects"),
    "select_proposal": ("Choosing a proposal", "Choosing the proposal"),
    "propose_grasps": ("Propose grasps", "Proposing grasps"),
    "plan_grasp": ("Planning the pick", "Planning the pick"),
    "plan_place": ("Planning the place", "Planning the place"),
    "plan_place_on": ("Planning the place", "Planning the place"),
    "plan_put_back": ("Planning the put back", "Planning the put back"),
    "plan_release": ("Planning the release", "Planning the release"),
    "plan_home": ("Planning the way home", "Planning the way home"),
    "plan_open_drawer": ("Planning the drawer", "Planning the drawer's opening"),
    "plan_close_drawer": ("Planning the drawer", "Planning the drawer's closing"),
    "plan_chain": ("Planning the chain", "Planning the chain"),
    "adopt_plan": ("Taking the plan", "Checking the plan"),
    "execute": ("The motion", "Moving the robot"),
    "execute_chain": ("The chain", "Running the chain"),
    "track_start": ("Tracking", "Starting to track"),
    "refine": ("Re-optimise", "Re-optimising the changed region"),
    "save": ("Save", "Saving the scene"),
    "load": ("Load", "Loading the scene"),
    "move_object": ("Moving the object", "Moving the object as a person would"),
}


def verb_name(verb: str | None) -> str:
    """The verb's name ("Query"), or the verb itself when it has none here."""
    return VERB_WORDS.get(verb or "", (verb or "the step", ""))[0]


def verb_running(verb: str | None) -> str:
    """What the page says while the verb runs ("Querying")."""
    return VERB_WORDS.get(verb or "", ("", f"{verb or 'working'}"))[1]


_ERROR_CLASS = re.compile(r"^[A-Z]\w*(Error|Exception|Refused\w*)?: ")


def reason_words(verb: str | None, message: str) -> str:
    """An engine's failure or refusal without the program's names: "plan_grasp failed:
    VerbRefusedError: plan_grasp: no grasps proposed; ..." -> "no grasps proposed; ..."."""
    text = message.strip()
    for prefix in (f"{verb} failed: ", f"{verb} cancelled"):
        if verb and text.startswith(prefix):
            text = text[len(prefix) :].lstrip(": ")
    text = _ERROR_CLASS.sub("", text)
    if verb and text.startswith(f"{verb}: "):
        text = text[len(verb) + 2 :]
    return text


# ---------------------------------------------------------------------------- plans
def plan_goal(plan: Any) -> str:
    """What a plan (robot_io.plans.Plan) does, in a few words: "pick the mug by its handle"."""
    meta = plan.meta if isinstance(plan.meta, dict) else {}
    query = meta.get("query") if isinstance(meta.get("query"), dict) else {}
    name = str(meta.get("holding") or query.get("object") or plan.target or "the object")
    if name.startswith("proposal "):  # a clicked object proposal: its name, if known
        number = name.removeprefix("proposal ")
        name = plan.target or (f"object proposal {int(number) + 1}" if number.isdigit() else name)
    name = _the(name)
    kind = plan.kind
    if kind == "grasp":
        part = query.get("part") or ""
        return f"pick {name}" + (f" by its {part}" if part else "")
    if kind == "place" and meta.get("place_on"):
        into = "in" if meta.get("in_drawer") else "on"
        return f"put {name} {into} {_the(str(meta['place_on']))}"
    if kind == "place" and isinstance(meta.get("place_at"), list) and len(meta["place_at"]) >= 2:
        x, y = meta["place_at"][:2]
        return f"place {name} at x {float(x):.3f}, y {float(y):.3f} m"
    if kind == "place":
        return f"place {name}"
    if kind == "reset":
        return f"put {name} back"
    if kind == "release":
        return f"let go of {name}"
    if kind == "home":
        return "move the arm home"
    if kind == "drawer":
        d = float(meta.get("distance_m", 0.0))
        return f"{'open' if d > 0 else 'close'} the drawer by {abs(d) * 100:.0f} cm"
    return f"{kind} {name}"


def _the(name: str) -> str:
    if not name or name.startswith(("the ", "a ", "an ", "object proposal ")):
        return name
    return f"the {name}"


@dataclass(frozen=True)
class ArmSpeeds:
    """The FR3's motion limits as franky 2.0 sets them by default, which its relative
    dynamics factor (the robot's, times each move's) scales: the plan's duration is
    estimated from them (a trapezoid in the larger of translation and rotation)."""

    translation_mps: float = 3.0  # [m/s]
    translation_mps2: float = 9.0  # [m/s²]
    rotation_radps: float = 2.5  # [rad/s]
    rotation_radps2: float = 17.0  # [rad/s²]
    joint_radps: float = 2.62  # the slowest joint [rad/s]
    joint_radps2: float = 10.0  # [rad/s²]
    gripper_mps: float = 0.05  # finger speed (FrankyRobot's gripper_speed_mps) [m/s]
    open_width_m: float = 0.08  # the hand's width when a plan starts, unknown otherwise [m]


def _trapezoid_s(distance: float, v_max: float, a_max: float) -> float:
    """The time of a rest-to-rest move over ``distance`` at most ``v_max``, ``a_max``."""
    if distance <= 0 or v_max <= 0 or a_max <= 0:
        return 0.0
    if distance <= v_max * v_max / a_max:  # never reaches v_max
        return 2.0 * float(np.sqrt(distance / a_max))
    return distance / v_max + v_max / a_max


def plan_duration_s(
    plan: Any,  # robot_io.plans.Plan
    *,
    T_base_ee_start: np.ndarray | None = None,  # [4, 4] the hand now (None: from step 1)
    q_start: np.ndarray | None = None,  # [7] the arm now (a joint move's start)
    dynamics_factor: float = 0.15,  # the robot's relative dynamics factor
    speeds: ArmSpeeds = ArmSpeeds(),
) -> float:
    """About how long ``plan`` takes [s]: each move a rest-to-rest profile at the scaled
    limits, each gripper move at finger speed, plus the waits."""
    from robot_io.plans import Close, Move, MoveJoints, Open, Wait

    T_prev = None if T_base_ee_start is None else np.asarray(T_base_ee_start, np.float64)
    q_prev = None if q_start is None else np.asarray(q_start, np.float64)
    width = speeds.open_width_m
    total = 0.0
    for s in plan.steps:
        if isinstance(s, Move):
            f = dynamics_factor * float(s.dynamics)
            T = np.asarray(s.T_base_ee, np.float64)
            if T_prev is not None:
                d = float(np.linalg.norm(T[:3, 3] - T_prev[:3, 3]))
                R = T_prev[:3, :3].T @ T[:3, :3]
                angle = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
                total += max(
                    _trapezoid_s(d, speeds.translation_mps * f, speeds.translation_mps2 * f),
                    _trapezoid_s(angle, speeds.rotation_radps * f, speeds.rotation_radps2 * f),
                )
            T_prev = T
        elif isinstance(s, MoveJoints):
            q = np.asarray(s.q_rad, np.float64)
            if q_prev is not None:
                delta = float(np.max(np.abs(q - q_prev)))
                f = dynamics_factor
                total += _trapezoid_s(delta, speeds.joint_radps * f, speeds.joint_radps2 * f)
            q_prev, T_prev = q, None  # the hand's pose after a joint move: not known here
        elif isinstance(s, (Open, Close)):
            total += abs(width - float(s.width_m)) / speeds.gripper_mps
            width = float(s.width_m)
        elif isinstance(s, Wait):
            total += float(s.duration_s)
    return total


def about_s(seconds: float) -> str:
    """A duration as the operator reads it: "about 25 s", "about 2 min"."""
    if seconds < 1.0:
        return "under 1 s"
    if seconds < 90.0:
        return f"about {round(seconds):.0f} s"
    return f"about {round(seconds / 60.0):.0f} min"


def plan_headline(plan: Any, duration_s: float) -> str:
    """ "Plan ready: pick the mug by its handle, 7 steps, about 25 s"."""
    n = len(plan.steps)
    return f"Plan ready: {plan_goal(plan)}, {n} step{'s' if n != 1 else ''}, {about_s(duration_s)}"


def plan_steps_md(plan: Any) -> str:
    """The plan's steps as a markdown list that wraps in a narrow panel (a code block would
    cut the coordinates off at the panel's edge): positions in the world frame [m]."""
    from robot_io.plans import Close, Move, MoveJoints, Open

    lines = []
    for i, s in enumerate(plan.steps):
        if isinstance(s, Move):
            T = plan.T_world_base @ s.T_base_ee
            p, a = T[:3, 3], T[:3, 2]
            text = (
                f"move to **{s.label}**: x {p[0]:+.3f}, y {p[1]:+.3f}, z {p[2]:+.3f} m; "
                f"pointing {a[0]:+.2f}, {a[1]:+.2f}, {a[2]:+.2f}; speed {s.dynamics:g}"
            )
        elif isinstance(s, Close):
            text = (
                f"close (**{s.label}**) to {s.width_m * 1000:.1f} mm at {s.force_n:g} N "
                f"(object {s.expected_width_m * 1000:.1f} mm)"
            )
        elif isinstance(s, Open):
            text = f"open (**{s.label}**) to {s.width_m * 1000:.1f} mm"
        elif isinstance(s, MoveJoints):
            q = ", ".join(f"{v:+.2f}" for v in s.q_rad)
            text = f"joints to **{s.label}**: {q} rad"
        else:
            text = f"wait (**{s.label}**) {s.duration_s:g} s"
        lines.append(f"{i + 1}. {text}")
    return "\n".join(lines)


def count_words(shown: int, total: int, what: str) -> str:
    """ "28 grasps" when all are shown, else "the top 10 of 28 grasps"."""
    return f"{total} {what}" if shown >= total else f"the top {shown} of {total} {what}"
