"""Value types of the grasp layer: ``Grasp`` and ``GraspResult``."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robot_io.suggestion import Suggestion


@dataclass(frozen=True)
class Grasp:
    """One parallel-jaw grasp; the frame convention is in ``grasp.gripper``'s docstring."""

    T_world_grasp: np.ndarray  # [4, 4] grasp (TCP) frame in the world
    width_m: float  # object width between the two contacts (≤ the gripper's opening)
    score: float  # geometric quality in [0, 1], higher is better
    contacts: np.ndarray  # [2, 3] world contact points (left = +y finger, right = -y finger)
    antipodal: bool = True  # both contact normals lie within the friction cone
    n_part_points: int = 0  # part points between the pads
    # What the score is made of (the operator's grasp card): each term in [0, 1] and its
    # weight, score = Σ weight·term / Σ weight (``SCORE_TERMS`` names them); empty for
    # grasps not ranked by terms (``grasp.bar``).
    terms: dict[str, float] = field(default_factory=dict)
    weights: dict[str, float] = field(default_factory=dict)
    # Geometry behind the terms, in the operator's units: the worse contact normal's angle
    # off the closing line [deg], the approach's angle off straight down [deg], the opening
    # left beside the object [m], the smaller pad's share of contact points on the part.
    geometry: dict[str, float] = field(default_factory=dict)

    @property
    def approach(self) -> np.ndarray:  # [3]
        """Approach direction in the world (grasp z axis)."""
        return self.T_world_grasp[:3, 2].copy()

    @property
    def closing_axis(self) -> np.ndarray:  # [3]
        """Closing axis in the world (grasp y axis)."""
        return self.T_world_grasp[:3, 1].copy()

    @property
    def p_world(self) -> np.ndarray:  # [3]
        """Grasp centre (TCP) in the world."""
        return self.T_world_grasp[:3, 3].copy()

    def to_dict(self) -> dict:
        return {
            "T_world_grasp": np.round(self.T_world_grasp, 6).tolist(),
            "width_m": round(float(self.width_m), 6),
            "score": round(float(self.score), 6),
            "contacts": np.round(self.contacts, 6).tolist(),
            "antipodal": bool(self.antipodal),
            "n_part_points": int(self.n_part_points),
            "terms": {k: round(float(v), 6) for k, v in self.terms.items()},
            "weights": {k: round(float(v), 6) for k, v in self.weights.items()},
            "geometry": {k: round(float(v), 6) for k, v in self.geometry.items()},
        }


# The score's terms, in the order of GraspConfig.score_weights(), then the pad sweep's.
SCORE_TERMS: tuple[str, ...] = ("antipodal", "support", "centring", "vertical", "purity")


# Stage names of ``GraspResult.counts``, in pipeline order.
STAGES: tuple[str, ...] = (
    "part_points",
    "sampled",
    "hands",
    "approach_ok",
    "collision_free",
    "above_table",
    "enough_points",
    "antipodal",
    "returned",
)


@dataclass(frozen=True)
class GraspResult:
    """Grasps sorted by score (best first); when empty, ``reason`` says why, ``stage`` names
    the stage that dropped every hand and ``suggestion`` the setting to try (checked: the
    proposal with it returns grasps; None when no single setting does)."""

    grasps: list[Grasp]
    reason: str | None = None
    timings: dict[str, float] = field(default_factory=dict)  # stage -> seconds
    counts: dict[str, int] = field(default_factory=dict)  # stage -> survivors (see STAGES)
    stage: str | None = None  # when empty: "part", "approach", "collision", "table", ...
    suggestion: Suggestion | None = None

    @property
    def ok(self) -> bool:
        return bool(self.grasps)

    def to_dict(self, top: int | None = None) -> dict:
        out: dict = {
            "grasps": [g.to_dict() for g in self.grasps[:top]],
            "seconds": {k: round(v, 6) for k, v in self.timings.items()},
            "counts": dict(self.counts),
        }
        if self.reason is not None:
            out["reason"] = self.reason
        if self.stage is not None:
            out["stage"] = self.stage
            out["suggestion"] = None if self.suggestion is None else self.suggestion.to_dict()
        return out
