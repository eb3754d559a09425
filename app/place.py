"""Where a held object may be put down: the spot check and the motion that carries it there.

Everything here is geometry on the Gaussians' centres in the world frame [m]; the engine
(``Engine.plan_place``) adds the arm's reach. A spot is refused, with the reason, when the
held object's footprint there (its Gaussians moved by the place motion, seen from above)

- sticks out past the table's edge (``off the table``),
- comes within ``PlaceConfig.margin_m`` of enough Gaussians of something else standing on
  the table (``occupied``),

or when the object did not stand on the table when it was grasped (placing keeps its
height, so it would be let go in the air).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from app.sources import TableInfo


@dataclass(frozen=True)
class PlaceConfig:
    """How free a spot must be."""

    margin_m: float = 0.02  # free space kept around the held object's footprint [m]
    # Gaussians this far above the table top stand on it (lower ones are the table) [m]
    above_table_m: float = 0.01
    min_opacity: float = 0.3  # fainter Gaussians (floaters) occupy nothing
    min_occupying: int = 5  # this many Gaussians in the footprint make the spot occupied
    # The held object's lowest Gaussians (2nd percentile) at most this far above the table
    # top: it stood on the table [m]
    max_standing_gap_m: float = 0.03

    def __post_init__(self) -> None:
        for name in ("margin_m", "above_table_m", "max_standing_gap_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"PlaceConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.min_occupying < 1:
            raise ValueError(f"PlaceConfig.min_occupying must be >= 1, got {self.min_occupying}")


def place_motion(
    points_world: np.ndarray,  # [N, 3] the held object's Gaussians where it was grasped
    x_m: float,
    y_m: float,
    yaw_deg: float | None = None,
) -> np.ndarray:  # [4, 4] world -> world
    """The object's rigid motion that puts its centre (the mean of its points, in x/y) at
    ``(x_m, y_m)`` on the same height, turned ``yaw_deg`` about the vertical (None: 0)."""
    pts = np.asarray(points_world, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"points_world must be [N, 3] with N > 0, got {pts.shape}")
    for name, v in (("x_m", x_m), ("y_m", y_m), ("yaw_deg", 0.0 if yaw_deg is None else yaw_deg)):
        if not np.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    c = pts[:, :2].mean(axis=0)
    a = np.deg2rad(0.0 if yaw_deg is None else float(yaw_deg))
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    T = np.eye(4)
    T[:2, :2] = R
    T[:2, 3] = np.array([x_m, y_m]) - R @ c
    return T


def check_spot(
    moved_points: np.ndarray,  # [N, 3] the held object's Gaussians at the spot
    other_points: np.ndarray,  # [M, 3] every other Gaussian of the scene
    other_opacity: np.ndarray,  # [M]
    table: TableInfo | None,
    config: PlaceConfig = PlaceConfig(),
    *,
    name: str = "object",
    grasped_points: np.ndarray | None = None,  # [N, 3] where it stood when grasped
) -> str | None:
    """None when the spot is free and on the table, else the reason it is refused."""
    from scipy.spatial import cKDTree

    moved = np.asarray(moved_points, dtype=np.float64)
    centre = moved[:, :2].mean(axis=0)
    at = f"({centre[0]:+.3f}, {centre[1]:+.3f}) m"
    if table is None:
        return f"the table is not known for this source: there is nothing to put the {name} on"
    if grasped_points is not None and len(grasped_points):
        gap = float(np.percentile(np.asarray(grasped_points)[:, 2], 2)) - table.height_m
        if gap > config.max_standing_gap_m:
            return (
                f"the {name} stood {gap * 100:.1f} cm above the table top when it was grasped; "
                "a place keeps its height, so it would be let go in the air"
            )
    lo = np.asarray(table.center_xy_m) - np.asarray(table.size_xy_m) / 2
    hi = np.asarray(table.center_xy_m) + np.asarray(table.size_xy_m) / 2
    xy = moved[:, :2]
    past = float(max(np.max(lo - xy), np.max(xy - hi), 0.0))
    if past > 0:
        return (
            f"{at} is off the table: the {name} would reach {past * 100:.1f} cm past its edge "
            f"(the table spans x {lo[0]:+.3f} .. {hi[0]:+.3f} m, y {lo[1]:+.3f} .. {hi[1]:+.3f} m)"
        )
    others = np.asarray(other_points, dtype=np.float64)
    keep = (others[:, 2] > table.height_m + config.above_table_m) & (
        np.asarray(other_opacity) >= config.min_opacity
    )
    others = others[keep]
    if len(others):
        dist, _ = cKDTree(xy).query(others[:, :2], distance_upper_bound=config.margin_m)
        near = np.isfinite(dist)
        n = int(near.sum())
        if n >= config.min_occupying:
            p = others[near][np.argmin(dist[near])]
            return (
                f"{at} is occupied: {n} Gaussians of something else stand within "
                f"{config.margin_m * 100:g} cm of the {name}'s footprint there (the nearest at "
                f"({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m)"
            )
    return None
