"""Why a grasp proposal came back empty, and what to try: the settings each sampler stage
depends on, the value that would let hands past the stage that dropped them all (computed
from those hands), and the check that the proposal with that value really gives grasps.

A stage offers ``Try``s (a setting and a value); ``propose_grasps`` runs the proposal again
with each in turn (at most :data:`MAX_RERUNS`) and keeps the first that returns grasps as
the result's :class:`~robot_io.suggestion.Suggestion`, its ``keeps`` the grasps returned.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from grasp.config import GraspConfig
from robot_io.suggestion import Suggestion, round_up

MAX_RERUNS = 2  # proposals run again to check the tries (each costs one proposal)


@dataclass(frozen=True)
class Try:
    """Setting ``setting`` to ``value`` would let ``passes`` hands past ``stage``."""

    stage: str
    setting: str  # "GraspConfig.friction_deg" or "GripperConfig.max_opening_m"
    value: float
    passes: int


def current(config: GraspConfig, setting: str) -> float:
    owner, name = setting.split(".")
    return float(getattr(config.gripper if owner == "GripperConfig" else config, name))


def with_setting(config: GraspConfig, setting: str, value: float) -> GraspConfig:
    owner, name = setting.split(".")
    if owner == "GripperConfig":
        return replace(config, gripper=replace(config.gripper, **{name: value}))
    cur = getattr(config, name)
    return replace(config, **{name: int(value) if type(cur) is int else float(value)})


def words(setting: str, value: float) -> str:
    """What trying ``value`` means, in the operator's words."""
    name = setting.split(".")[1]
    mm = f"{value * 1000:g} mm"
    return {
        "max_approach_angle_deg": f"allow approaches up to {value:g}° from straight down",
        "collision_margin_m": f"lower the collision margin to {mm}",
        "max_opening_m": f"use a hand that opens {mm}",
        "table_clearance_m": f"lower the clearance over the table to {mm}",
        "min_points": f"need only {value:g} part points between the pads",
        "min_part_fraction": f"let the part be only {value:.0%} of what is between the pads",
        "min_contact_part_fraction": f"let the part be only {value:.0%} of each pad's contacts",
        "open_clearance_m": f"need only {mm} free beside the part at full opening",
        "friction_deg": f"widen the friction cone to {value:g}°",
    }.get(name, f"set it to {value:g}")


def narrowest_m(points: np.ndarray, n_dirs: int = 200) -> float:  # [M, 3]
    """How wide the part is at its narrowest: its least extent over its principal axes and
    the world axes and ``n_dirs`` directions over the half sphere (a cube's principal axes
    are any)."""
    if len(points) < 2:
        return 0.0
    c = points - points.mean(0)
    k = np.arange(n_dirs) + 0.5
    z = k / n_dirs  # Fibonacci points on the upper half sphere
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z**2)
    dirs = np.c_[r * np.cos(phi), r * np.sin(phi), z]
    dirs = np.concatenate([dirs, np.eye(3), np.linalg.eigh(c.T @ c)[1].T])  # [D+6, 3]
    proj = c @ dirs.T  # [M, D+6]
    return float((proj.max(0) - proj.min(0)).min())


def too_wide(part_points: np.ndarray, config: GraspConfig, stage: str) -> tuple[str, Try] | None:
    """When the part is wider at its narrowest than the hand opens: the words and a hand
    opening that fits it. The hand's P placements along the closing axis are opening/(P-1)
    apart, so one lands within half that of the centre only when the opening exceeds the
    width (with the collision margin and the room beside it each side) by that much: the
    width x (P-1)/(P-2), in 5 mm steps (a 12 cm cube: 130 mm gave no grasp, 140 mm 45)."""
    g = config.gripper
    width = narrowest_m(part_points)
    if width < g.max_opening_m:  # it fits: a margin or a clearance is what to look at
        return None
    held = width + 2.0 * (config.collision_margin_m + config.open_clearance_m)
    p = config.num_placements
    need = round_up(held * (p - 1) / (p - 2) if p > 2 else held, 0.005)
    why = (
        f"the part is too wide for the hand: {width * 1000:.0f} mm across at its narrowest, "
        f"the hand opens {g.max_opening_m * 1000:g} mm (GripperConfig.max_opening_m)"
    )
    return why, Try(stage, "GripperConfig.max_opening_m", need, 0)


def checked(
    tries: list[Try], config: GraspConfig, rerun
) -> tuple[Suggestion | None, str]:  # rerun: GraspConfig -> GraspResult
    """The first try whose rerun returns grasps, as a Suggestion, and the words to add to
    the reason ("" when none does)."""
    for t in tries[:MAX_RERUNS]:
        got = rerun(with_setting(config, t.setting, t.value))
        if got.grasps:
            tip = Suggestion(
                t.stage, t.setting, current(config, t.setting), t.value, len(got.grasps), "grasps"
            )
            n = f"{tip.keeps} grasp" + ("s" if tip.keeps != 1 else "")
            said = f"{words(t.setting, t.value)} ({t.setting}): that gives {n}"
            return tip, f"; {said}"
    if not tries:
        return None, ""
    said = " or ".join(f"{words(t.setting, t.value)} ({t.setting})" for t in tries[:MAX_RERUNS])
    return None, f"; no single setting changes that ({said} still gives no grasp)"
