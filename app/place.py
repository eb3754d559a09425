"""Where a held object may be put down: the spot check and the motion that carries it there.

Everything here is geometry on the Gaussians' centres in the world frame [m]; the engine
(``Engine.plan_place``) adds the arm's reach. A spot is refused, with the reason, when the
held object's footprint there (its Gaussians moved by the place motion, seen from above)

- sticks out past the table's edge (``off the table``),
- comes within ``PlaceConfig.margin_m`` of enough Gaussians of something else standing on
  the table (``occupied``),

or when the object did not stand on the table when it was grasped (placing keeps its
height, so it would be let go in the air).

A place *on* something (``Engine.plan_place_on``: "pan", "block", "drawer") first finds the
spot with :func:`spot_on`: a height map of the receptacle's Gaussians, a cell whose
neighbourhood holds the held object's footprint plus the margin, flat under the footprint
and free of other Gaussians; the object's bottom then goes to that surface's height
(:func:`place_motion` with ``z_m``) and :func:`check_spot` checks it against that support
surface instead of the table.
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
    # spot_on: the receptacle's height map has cells this wide [m] ...
    cell_m: float = 0.01
    # ... and a cell needs this many of the receptacle's Gaussians to count as its surface
    # (a built pan has ~1.5 Gaussians per 1 cm cell of its floor: 2 left only its rim)
    min_cell_points: int = 1
    # The cells under the held object's footprint may differ this much in height and still
    # count as flat (the object would rest tilted on a larger step) [m]
    flat_tolerance_m: float = 0.01
    # Holes up to about twice this wide in the receptacle's height map (cells the scan left
    # without Gaussians) are closed: surface of unknown height between surface cells [m]
    fill_holes_m: float = 0.02

    def __post_init__(self) -> None:
        for name in (
            "margin_m",
            "above_table_m",
            "max_standing_gap_m",
            "flat_tolerance_m",
            "fill_holes_m",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"PlaceConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.min_occupying < 1:
            raise ValueError(f"PlaceConfig.min_occupying must be >= 1, got {self.min_occupying}")
        if self.cell_m <= 0:
            raise ValueError(f"PlaceConfig.cell_m must be > 0, got {self.cell_m}")
        if self.min_cell_points < 1:
            raise ValueError(
                f"PlaceConfig.min_cell_points must be >= 1, got {self.min_cell_points}"
            )


def place_motion(
    points_world: np.ndarray,  # [N, 3] the held object's Gaussians where it was grasped
    x_m: float,
    y_m: float,
    yaw_deg: float | None = None,
    z_m: float | None = None,
) -> np.ndarray:  # [4, 4] world -> world
    """The object's rigid motion that puts its centre (the mean of its points, in x/y) at
    ``(x_m, y_m)``, turned ``yaw_deg`` about the vertical (None: 0), on the same height, or
    (``z_m``) with its bottom (:func:`bottom_z`) at height ``z_m``."""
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
    if z_m is not None:
        if not np.isfinite(z_m):
            raise ValueError(f"z_m must be a finite number, got {z_m!r}")
        T[2, 3] = float(z_m) - bottom_z(pts)
    return T


def bottom_z(points_world: np.ndarray) -> float:  # [N, 3] -> [m]
    """Where an object's bottom is: its points' 2nd height percentile (a few low floaters
    or the blur of the table contact do not count)."""
    return float(np.percentile(np.asarray(points_world)[:, 2], 2))


def check_spot(
    moved_points: np.ndarray,  # [N, 3] the held object's Gaussians at the spot
    other_points: np.ndarray,  # [M, 3] every other Gaussian of the scene
    other_opacity: np.ndarray,  # [M]
    table: TableInfo | None,
    config: PlaceConfig = PlaceConfig(),
    *,
    name: str = "object",
    grasped_points: np.ndarray | None = None,  # [N, 3] where it stood when grasped
    support_z_m: float | None = None,
    support: str = "",
) -> str | None:
    """None when the spot is free and on the table, else the reason it is refused.

    ``support_z_m``: the spot is on a receptacle (``support`` names it) whose surface is at
    this height: the moved object must rest on it, and only Gaussians above that surface
    occupy (``other_points`` then leaves out the receptacle's own)."""
    from scipy.spatial import cKDTree

    moved = np.asarray(moved_points, dtype=np.float64)
    centre = moved[:, :2].mean(axis=0)
    at = f"({centre[0]:+.3f}, {centre[1]:+.3f}) m"
    if table is None:
        return f"the table is not known for this source: there is nothing to put the {name} on"
    floor = table.height_m if support_z_m is None else float(support_z_m)
    if support_z_m is not None:
        gap = bottom_z(moved) - floor
        if abs(gap) > config.max_standing_gap_m:
            return (
                f"{at}: the {name}'s bottom would be {gap * 100:+.1f} cm from the top of the "
                f"{support or 'receptacle'} at {floor:+.3f} m: it would not rest on it"
            )
    elif grasped_points is not None and len(grasped_points):
        gap = bottom_z(grasped_points) - table.height_m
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
    keep = (others[:, 2] > floor + config.above_table_m) & (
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


def spot_on(
    receptacle_points: np.ndarray,  # [R, 3] the receptacle's Gaussians
    held_points: np.ndarray,  # [K, 3] the held object's Gaussians
    other_points: np.ndarray | None = None,  # [M, 3] everything else (neither of the two)
    other_opacity: np.ndarray | None = None,  # [M]
    yaw_deg: float | None = None,
    config: PlaceConfig = PlaceConfig(),
    *,
    name: str = "object",
    receptacle: str = "receptacle",
) -> tuple[float, float, float] | str:
    """The free, flat spot on (or in) the receptacle nearest its middle, as the held object's
    centre ``(x_m, y_m)`` and the surface height ``z_m`` its bottom goes to; else the reason.

    The receptacle's surface is a height map: per ``cell_m`` cell with ``min_cell_points``
    of its Gaussians, the highest one (a pan's floor inside its rim, a block's top). A spot
    needs the held object's footprint (its points seen from above, turned ``yaw_deg``) and
    ``margin_m`` around it on receptacle cells, the cells under the footprint within
    ``flat_tolerance_m`` of each other (it rests on the highest), and fewer than
    ``min_occupying`` opaque other Gaussians above that surface within ``margin_m`` of it.
    """
    from scipy.spatial import cKDTree

    rec = np.asarray(receptacle_points, dtype=np.float64).reshape(-1, 3)
    held = np.asarray(held_points, dtype=np.float64)
    if held.ndim != 2 or held.shape[1] != 3 or len(held) == 0:
        raise ValueError(f"held_points must be [K, 3] with K > 0, got {held.shape}")
    cell = config.cell_m
    if len(rec) < config.min_cell_points:
        return f"the {receptacle} has no Gaussians to put the {name} on ({len(rec)} found)"
    # The receptacle's height map on an integer grid, its holes (cells the scan left without
    # Gaussians, surrounded by surface) closed: they count as surface of unknown height.
    fill = int(np.ceil(config.fill_holes_m / cell))
    pad = fill + 2
    origin = rec[:, :2].min(axis=0) - pad * cell
    ij = np.floor((rec[:, :2] - origin) / cell).astype(np.int64)
    shape = tuple(ij.max(axis=0) + pad + 1)
    count = np.zeros(shape, np.int64)
    np.add.at(count, (ij[:, 0], ij[:, 1]), 1)
    top = np.full(shape, -np.inf)
    np.maximum.at(top, (ij[:, 0], ij[:, 1]), rec[:, 2])
    known = count >= config.min_cell_points
    if not known.any():
        return f"the {receptacle}'s Gaussians are too sparse to find its surface"
    surface = known
    if fill > 0:
        from scipy.ndimage import binary_closing

        surface = known | binary_closing(known, structure=_disk(fill))
    top[~known] = np.nan
    # The held object's footprint, as cell offsets from the cell of its centre.
    a = np.deg2rad(0.0 if yaw_deg is None else float(yaw_deg))
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    rel = (held[:, :2] - held[:, :2].mean(axis=0)) @ R.T  # [K, 2]
    foot = np.unique(np.round(rel / cell).astype(np.int64), axis=0)  # [F, 2]
    reach = int(np.ceil(config.margin_m / cell))
    ring = np.argwhere(_disk(reach, config.margin_m / cell)) - reach  # [P, 2] cell offsets
    padded = np.unique((foot[:, None, :] + ring[None, :, :]).reshape(-1, 2), axis=0)
    cells = np.argwhere(surface)  # [C, 2] candidate centre cells
    middle = cells.mean(axis=0)
    cells = cells[np.argsort(np.linalg.norm(cells - middle, axis=1), kind="stable")]

    def on_grid(idx: np.ndarray) -> np.ndarray:  # [..., 2] -> [...] bool: a surface cell
        ok = np.all((idx >= 0) & (idx < np.array(shape)), axis=-1)
        out = np.zeros(idx.shape[:-1], bool)
        out[ok] = surface[idx[ok][:, 0], idx[ok][:, 1]]
        return out

    inside = on_grid(cells[:, None, :] + padded[None, :, :]).all(axis=1)  # [C]
    if not inside.any():
        span = (cells.max(axis=0) - cells.min(axis=0) + 1) * cell
        need = (padded.max(axis=0) - padded.min(axis=0) + 1) * cell
        return (
            f"the {receptacle} is too small for the {name}: its surface spans "
            f"{span[0] * 100:.0f} x {span[1] * 100:.0f} cm, the {name}'s footprint with "
            f"{config.margin_m * 100:g} cm margin needs "
            f"{need[0] * 100:.0f} x {need[1] * 100:.0f} cm"
        )
    others = np.zeros((0, 3))
    if other_points is not None and len(other_points):
        others = np.asarray(other_points, dtype=np.float64)
        if other_opacity is not None:
            others = others[np.asarray(other_opacity) >= config.min_opacity]
    flat_found, occupied = 0, None
    for c in cells[inside]:
        under = c[None, :] + foot
        z = top[under[:, 0], under[:, 1]]
        z = z[np.isfinite(z)]  # closed holes have no height of their own
        if not len(z) or z.max() - z.min() > config.flat_tolerance_m:
            continue
        flat_found += 1
        z_top = float(z.max())
        xy = origin + (c + 0.5) * cell
        near = others[others[:, 2] > z_top + config.above_table_m]
        if len(near):
            dist, _ = cKDTree(xy + rel).query(near[:, :2], distance_upper_bound=config.margin_m)
            n = int(np.isfinite(dist).sum())
            if n >= config.min_occupying:
                occupied = occupied or (n, xy)
                continue
        return float(xy[0]), float(xy[1]), z_top
    if flat_found == 0:
        return (
            f"no flat spot on the {receptacle} for the {name}: under every footprint that fits, "
            f"its surface steps more than {config.flat_tolerance_m * 100:g} cm"
        )
    n, xy = occupied
    return (
        f"every flat spot on the {receptacle} is occupied (the middle one at "
        f"({xy[0]:+.3f}, {xy[1]:+.3f}) m by {n} Gaussians of something else)"
    )


def _disk(reach: int, radius: float | None = None) -> np.ndarray:
    """[2r+1, 2r+1] bool: the cells within ``radius`` (cells; default ``reach``) of the middle."""
    r = reach if radius is None else radius
    i, j = np.mgrid[-reach : reach + 1, -reach : reach + 1]
    return i * i + j * j <= r * r + 1e-9
