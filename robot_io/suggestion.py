"""``Suggestion``: the setting an empty result names, and the value to try, computed from the
data (what a query or a grasp proposal returns beside its reason when nothing survived)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Suggestion:
    """Try ``setting`` = ``suggested`` (now ``current``): ``stage`` would then keep
    ``keeps`` ``what`` (Gaussians, hands) instead of none."""

    stage: str  # the stage that dropped everything, in operator words ("DBSCAN clustering")
    setting: str  # the setting's name, e.g. "QueryConfig.part_threshold"
    current: float
    suggested: float
    keeps: int  # what that stage keeps at the suggested value
    what: str  # the unit of ``keeps``: "Gaussians" or "hands"

    def to_dict(self) -> dict:
        return {
            "stage": self.stage,
            "setting": self.setting,
            "current": _rounded(self.current),
            "suggested": _rounded(self.suggested),
            "keeps": int(self.keeps),
            "what": self.what,
        }


def _rounded(v: float) -> float:
    return round(float(v), 6)


def round_down(x: float, step: float) -> float:
    """A multiple of ``step`` at or below ``x`` (a threshold that still keeps x; callers
    count what it keeps with the stage's own test, so float rounding cannot lie)."""
    return round(math.floor(x / step) * step, 10)


def round_up(x: float, step: float) -> float:
    """A multiple of ``step`` above ``x`` (a limit that admits x; see :func:`round_down`)."""
    return round((math.floor(x / step) + 1) * step, 10)
