"""Where an object goes into an opened drawer, from what the scan shows of the drawer.

The scan sees the drawer shut: no Gaussian shows its inside, and its receptacle query
("drawer") selects the whole cabinet, whose top is the flat surface ``app.place.spot_on``
finds. What the engine does know is the drawer's front panel (its Gaussians, slid with the
pull), the way it slides (``n``) and how far it was pulled. The opened space lies between
where the front stood (the carcass's front) and the front's inner face, as wide as the
front less the side walls, its floor a little above the front's lower edge. The few numbers
that no scan of a shut drawer shows (the front's thickness, the walls, the floor's height
over the front's edge) are assumptions of ``DrawerSpotConfig``, each documented.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DrawerSpotConfig:
    """The unseen inside of a drawer, relative to its front panel's Gaussians."""

    front_thickness_m: float = 0.016
    """The front's inner face lies this far behind its seen (outer) face [m] (the simulated
    cabinet's front is 12 mm; its Gaussians lay 4-5 mm in front of it on seed 0)."""
    side_m: float = 0.025
    """The inside starts this far in from each side of the front [m] (carcass wall, gap and
    the drawer's own wall: 21 mm on the simulated cabinet)."""
    floor_m: float = 0.02
    """The drawer's floor stands this far above the front's lower edge [m] (15 mm on the
    simulated cabinet: a little high, so that the object is let go above it, not into it)."""
    clearance_m: float = 0.0075
    """Kept free between what is put in (object and hand) and the inside's walls [m]: a
    mug held by its handle, with the part of the hand's housing that comes below the
    front's top edge, spanned 15.9 cm along the pull on seed 0; the simulated cabinet's
    whole travel (18 cm) leaves 17.4 cm inside."""


def floor_z(front: np.ndarray, config: DrawerSpotConfig = DrawerSpotConfig()) -> float:
    """The drawer's floor height [m] from its front's Gaussians [F, 3]: the front's lower
    edge (2nd height percentile) plus ``config.floor_m``."""
    return float(np.percentile(np.asarray(front)[:, 2], 2)) + config.floor_m


def spot_in_drawer(
    front: np.ndarray,  # [F, 3] the front panel's Gaussian means, where the pull left them
    n_world: np.ndarray,  # [3] unit, level: the way the drawer opens
    opening_m: float,  # how far it is open [m]
    footprint: np.ndarray,  # [K, 2] what goes in (object, hand) from above, about its centre
    config: DrawerSpotConfig = DrawerSpotConfig(),
) -> tuple[float, float, float] | str:
    """``(x_m, y_m, z_m)``: where the centre of ``footprint`` goes, the floor's height;
    else why it does not fit."""
    front = np.asarray(front, dtype=np.float64).reshape(-1, 3)
    if len(front) < 10:
        return f"the drawer's front shows {len(front)} Gaussians (need 10) to place into it"
    n = np.asarray(n_world, dtype=np.float64)
    n = np.array([n[0], n[1]]) / np.linalg.norm(n[:2])
    a = np.array([-n[1], n[0]])  # across the drawer, level
    s, t = front[:, :2] @ n, front[:, :2] @ a
    s_out = float(np.percentile(s, 95))
    t_lo, t_hi = (float(v) for v in np.percentile(t, [2, 98]))
    c = config.clearance_m
    # Along n: from the carcass's front (taken a front's thickness behind the front's face
    # when shut: an overlay front; the simulated one sits half inside, 5 mm less deep) to
    # the front's inner face now: as long as the pull.
    t_f = config.front_thickness_m
    r_lo, r_hi = s_out - opening_m - t_f + c, s_out - t_f - c
    q_lo, q_hi = t_lo + config.side_m + c, t_hi - config.side_m - c
    fp = np.asarray(footprint, dtype=np.float64).reshape(-1, 2)
    fs, ft = fp @ n, fp @ a
    need_s, need_t = float(fs.max() - fs.min()), float(ft.max() - ft.min())
    if need_s > r_hi - r_lo:
        return (
            f"the drawer opened {opening_m * 100:.1f} cm leaves {max(0.0, r_hi - r_lo) * 100:.1f} "
            f"cm inside (with {c * 100:g} cm kept free at each end); what goes in (object and "
            f"hand) spans {need_s * 100:.1f} cm along its pull: open it further"
        )
    if need_t > q_hi - q_lo:
        return (
            f"the drawer is {max(0.0, q_hi - q_lo) * 100:.1f} cm wide inside; what goes in "
            f"spans {need_t * 100:.1f} cm across it"
        )
    s_c = (r_lo + r_hi) / 2 - (fs.max() + fs.min()) / 2
    t_c = (q_lo + q_hi) / 2 - (ft.max() + ft.min()) / 2
    xy = s_c * n + t_c * a
    return float(xy[0]), float(xy[1]), floor_z(front, config)
