"""Grasps that close across a thin bar (a drawer's handle), from the bar's Gaussians.

The antipodal sampler draws from the part's rendered surface; a 12 mm bar standing 35 mm
off a drawer front renders as a few points (8 of 31 Gaussians on seed 0), and the hands it
finds there closed along the bar, not across it. A bar is simpler than that: its Gaussians
give its long axis, its centre and its thickness, and a hand that approaches the front
along -n with its closing axis square to the bar and to n holds it, the pads above and
below the bar. This module builds such hands analytically and keeps the ones whose
gripper boxes are free of the scene's other Gaussians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from grasp.gripper import FRANKA_HAND, GripperConfig, box_bounds
from grasp.types import Grasp, GraspResult
from robot_io.geometry import unit


@dataclass(frozen=True)
class BarConfig:
    """How hands on a thin bar are built and checked."""

    middle_fraction: float = 0.5
    """The bar's cross-section is measured on this middle share of its length (its ends
    meet the posts that hold it off the front)."""
    offsets_m: tuple[float, ...] = (0.0, -0.012, 0.012, -0.024, 0.024)
    """Hand centres along the bar from its middle, tried in this order [m]."""
    min_points: int = 5
    """Fewest Gaussians of the bar's middle that make a bar."""
    collision_margin_m: float = 0.003
    """Clearance added around every gripper box [m]."""
    min_opacity: float = 0.3
    """Gaussians at least this opaque count as obstacles."""
    max_obstacle_points: int = 2
    """A hand whose boxes hold more than this many obstacle Gaussians collides (a floater
    or two in a box is blur, not a board)."""
    min_width_m: float = 0.006
    """The width a hand is planned to close on is at least this [m]."""
    depth_m: float = 0.012
    """The bar's depth along n where its Gaussians show less (they show its outer face,
    seen from in front): its centre is taken this half-depth behind the face [m]."""
    pitches_deg: tuple[float, ...] = (15.0, 10.0, 20.0, 25.0, 5.0, 30.0, 0.0)
    """Approach angles below level, tried in this order [deg]. Level, the closing axis is
    vertical and the hand's 20 cm housing reaches 10 cm below the bar: a bar 10 cm above
    the table puts it on the table. Pitched down, the housing rises; pitched too far, the
    inner finger meets the front the bar stands off."""


@dataclass(frozen=True)
class BarSection:
    """A bar as its Gaussians show it, in the world."""

    centre: np.ndarray  # [3] middle of the bar (its cross-section's centre)
    axis: np.ndarray  # [3] unit, along the bar (square to n)
    closing: np.ndarray  # [3] unit, square to the bar and to n (across its thickness)
    thickness_m: float  # extent across the bar along ``closing``
    face_m: float  # how far the bar's outer face lies beyond ``centre`` along n
    length_m: float  # extent along ``axis``


def bar_axis(points: np.ndarray) -> np.ndarray:  # [K, 3] -> [3] unit
    """The main direction of a bar's points (their first principal axis), either sign."""
    return np.linalg.svd(points - points.mean(axis=0), full_matrices=False)[2][0]


def bar_section(
    bar: np.ndarray,  # [K, 3] the bar's Gaussian means (world)
    n_world: np.ndarray,  # [3] unit, out of the front the bar stands off
    config: BarConfig = BarConfig(),
) -> BarSection | str:
    """The bar's centre, axis and cross-section, or why there is no bar."""
    bar = np.asarray(bar, dtype=np.float64).reshape(-1, 3)
    n = unit(np.asarray(n_world, dtype=np.float64))
    if len(bar) < config.min_points:
        return f"{len(bar)} Gaussians on the bar (need {config.min_points})"
    flat = bar - np.outer(bar @ n, n)  # the bar seen along n
    c = flat.mean(axis=0)
    axis = bar_axis(flat)
    axis = unit(axis - (axis @ n) * n)
    closing = unit(np.cross(n, axis))
    t = (bar - c) @ axis
    lo, hi = np.percentile(t, [2, 98])
    mid = bar[np.abs(t - (lo + hi) / 2) <= config.middle_fraction * (hi - lo) / 2]
    if len(mid) < config.min_points:
        return f"{len(mid)} Gaussians in the bar's middle (need {config.min_points})"
    s, y = mid @ n, mid @ closing
    s_hi = np.percentile(s, 95)
    y_lo, y_hi = np.percentile(y, [5, 95])
    # Seen from in front, the outer face (s_hi) shows best; the bar is taken as deep along
    # n as it is thick across, so its centre lies half that thickness behind the face.
    thick = float(y_hi - y_lo)
    s_c = s_hi - max(thick, config.depth_m) / 2
    centre = (c @ axis + (lo + hi) / 2) * axis + (y_lo + y_hi) / 2 * closing + s_c * n
    return BarSection(centre, axis, closing, thick, float(s_hi - s_c), float(hi - lo))


def bar_grasps(
    section: BarSection,
    n_world: np.ndarray,  # [3] unit, out of the front
    obstacles: np.ndarray,  # [M, 3] every other Gaussian's mean (world), for collision
    obstacle_opacity: np.ndarray,  # [M]
    gripper: GripperConfig = FRANKA_HAND,
    config: BarConfig = BarConfig(),
) -> GraspResult:
    """Hands on the bar at ``config.offsets_m`` along it and ``config.pitches_deg`` below
    level, approaching the front along -n (pitched down) with the pads either side of the
    bar, across it: the collision-free ones, in the configs' order."""
    n = unit(np.asarray(n_world, dtype=np.float64))
    u = section.closing if section.closing[2] >= 0 else -section.closing  # up, square to the bar
    pts = np.asarray(obstacles, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.asarray(obstacle_opacity).reshape(-1) >= config.min_opacity]
    lo, hi = box_bounds(gripper, gripper.max_opening_m, config.collision_margin_m)
    across = max(section.thickness_m, config.depth_m)
    width = float(np.clip(across, config.min_width_m, gripper.max_opening_m))
    out, collided, tried = [], 0, 0
    rank = len(config.pitches_deg) * len(config.offsets_m)
    for pitch in config.pitches_deg:
        a = np.deg2rad(pitch)
        z = -n * np.cos(a) - u * np.sin(a)
        y = u * np.cos(a) - n * np.sin(a)
        R = np.stack([np.cross(y, z), y, z], axis=1)
        for off in config.offsets_m:
            if abs(off) > section.length_m / 2:
                continue
            tried += 1
            p = section.centre + off * section.axis
            local = (pts - p) @ R  # obstacle points in the hand's axes
            inside = np.all((local[:, None, :] > lo) & (local[:, None, :] < hi), axis=2)
            if int(inside.any(axis=1).sum()) > config.max_obstacle_points:
                collided += 1
                continue
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, p
            contacts = np.stack([p + y * width / 2, p - y * width / 2])
            out.append(Grasp(T, width, 1.0 - len(out) / rank, contacts, antipodal=True))
    counts = {"bar_hands": tried, "bar_collided": collided, "returned": len(out)}
    reason = None if out else f"every hand on the bar collides ({tried} tried)"
    return GraspResult(out, reason, {}, counts)


def front_normal(
    front: np.ndarray,  # [F, 3] the drawer front's Gaussian means (world)
    towards: np.ndarray,  # [3] a direction out of the front (e.g. handle minus body)
    up: np.ndarray = np.array([0.0, 0.0, 1.0]),  # [3]
    min_points: int = 20,
) -> np.ndarray | None:  # [3] unit, horizontal, out of the front; None: not a panel
    """The normal of a drawer's front panel (its Gaussians' thinnest direction), level and
    pointing along ``towards``; None when too few Gaussians or not flat."""
    front = np.asarray(front, dtype=np.float64).reshape(-1, 3)
    if len(front) < min_points:
        return None
    sv, vt = np.linalg.svd(front - front.mean(axis=0), full_matrices=False)[1:]
    if sv[2] > 0.5 * sv[1]:  # not a panel: no direction much thinner than the others
        return None
    n = vt[2] - (vt[2] @ up) * up
    if np.linalg.norm(n) < 0.5:  # the thinnest direction is up: a lid, not a front
        return None
    n = unit(n)
    return n if n @ towards >= 0 else -n
