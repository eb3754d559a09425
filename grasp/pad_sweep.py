"""What each pad sweeps through before it meets the part, counted in Gaussians.

A hand is checked against a rendered surface cloud, which shows opaque surfaces only. Near
where a mug's handle joins its body the scene holds the body as faint Gaussians (opacity
0.01-0.03) whose centres lie a few millimetres outside the pads' slice, so the cloud shows
handle only, while on the true geometry that pad meets the body first. Here every non-part
Gaussian counts, with its size: its opacity is added to a pad's mass when its centre lies
within ``sigmas`` of its largest axis of the box the pad sweeps from full opening to its
contact (``pad_sweep_mass``). ``propose_on_scene`` scores hands by it
(``SurfaceConfig.pad_sweep_weight``). ``pad_sweep_mass_loop`` is the plain twin the tests
hold the vectorised one against.
"""

from __future__ import annotations

import numpy as np

from grasp.gripper import FRANKA_HAND, GripperConfig, closing_region


def _sweep_box(
    gripper: GripperConfig, y_contact: float, side: int, tol: float
) -> tuple[np.ndarray, np.ndarray]:  # lo [3], hi [3] in the grasp frame
    """The box one pad sweeps: its face from full opening in to ``tol`` past the contact."""
    lo, hi = closing_region(gripper)
    if side > 0:
        lo[1] = y_contact - tol
    else:
        hi[1] = y_contact + tol
    return lo, hi


def pad_sweep_mass(
    T_world_grasp: np.ndarray,  # [G, 4, 4]
    contacts: np.ndarray,  # [G, 2, 3] world (left = +y pad, right = -y pad)
    means: np.ndarray,  # [M, 3] the Gaussians to count (world)
    sigma: np.ndarray,  # [M] their largest axis [m]
    opacity: np.ndarray,  # [M]
    *,
    gripper: GripperConfig = FRANKA_HAND,
    contact_tolerance_m: float = 0.003,
    sigmas: float = 1.0,
) -> np.ndarray:  # [G, 2] opacity mass in the left / right pad's sweep
    """Per hand and pad, the summed opacity of the Gaussians within ``sigmas`` σ of the box
    the pad sweeps (``_sweep_box``). Candidates come from one ball query per box (its
    half-diagonal plus the largest reach), so the cost follows what lies near the pads."""
    from scipy.spatial import cKDTree

    T = np.asarray(T_world_grasp, np.float64).reshape(-1, 4, 4)
    c = np.asarray(contacts, np.float64).reshape(-1, 2, 3)
    p = np.asarray(means, np.float64).reshape(-1, 3)
    reach = sigmas * np.asarray(sigma, np.float64).reshape(-1)
    op = np.asarray(opacity, np.float64).reshape(-1)
    G = len(T)
    out = np.zeros((G, 2))
    if G == 0 or len(p) == 0:
        return out
    R, t = T[:, :3, :3], T[:, :3, 3]
    y_c = np.einsum("gij,gki->gkj", R, c - t[:, None])[..., 1]  # [G, 2] grasp-frame y
    lo, hi = closing_region(gripper)  # x: the pad's width, z: its height, y: the opening
    x_half, half, (z_lo, z_hi) = hi[0], hi[1], (lo[2], hi[2])
    side = np.array([1.0, -1.0])
    start = side[None] * y_c - contact_tolerance_m  # [G, 2] outwards coordinate of the box
    # Box centres and half-diagonals, in the grasp frame then the world.
    y_mid = side[None] * (np.maximum(start, -half) + half) / 2.0  # [G, 2]
    extent_y = np.maximum(half - start, 0.0) / 2.0
    local_c = np.stack(
        [np.zeros_like(y_mid), y_mid, np.full_like(y_mid, (z_lo + z_hi) / 2.0)], -1
    )  # [G, 2, 3]
    world_c = np.einsum("gij,gkj->gki", R, local_c) + t[:, None]
    radius = np.sqrt(x_half**2 + extent_y**2 + ((z_hi - z_lo) / 2.0) ** 2) + float(reach.max())
    tree = cKDTree(p)
    lists = tree.query_ball_point(world_c.reshape(-1, 3), radius.reshape(-1))
    lens = np.fromiter((len(x) for x in lists), np.int64, len(lists))
    if lens.sum() == 0:
        return out
    box = np.repeat(np.arange(2 * G), lens)  # [P] which (hand, pad)
    m = np.concatenate([np.asarray(x, np.int64) for x in lists if len(x)])  # [P]
    g, k = box // 2, box % 2
    q = np.einsum("pij,pi->pj", R[g], p[m] - t[g])  # [P, 3] grasp frame
    dx = np.maximum(np.abs(q[:, 0]) - x_half, 0.0)
    dz = np.maximum(np.maximum(z_lo - q[:, 2], q[:, 2] - z_hi), 0.0)
    ys = side[k] * q[:, 1]
    dy = np.maximum(np.maximum(start[g, k] - ys, ys - half), 0.0)
    near = dx**2 + dy**2 + dz**2 <= reach[m] ** 2
    np.add.at(out, (g[near], k[near]), op[m[near]])
    return out


def pad_sweep_mass_loop(
    T_world_grasp: np.ndarray,
    contacts: np.ndarray,
    means: np.ndarray,
    sigma: np.ndarray,
    opacity: np.ndarray,
    *,
    gripper: GripperConfig = FRANKA_HAND,
    contact_tolerance_m: float = 0.003,
    sigmas: float = 1.0,
) -> np.ndarray:  # [G, 2]
    """:func:`pad_sweep_mass`, one hand, pad and Gaussian at a time."""
    out = np.zeros((len(T_world_grasp), 2))
    for g, T in enumerate(T_world_grasp):
        T_inv = np.linalg.inv(T)
        for k, side in enumerate((1, -1)):
            y_c = (T_inv[:3, :3] @ contacts[g][k] + T_inv[:3, 3])[1]
            lo, hi = _sweep_box(gripper, y_c, side, contact_tolerance_m)
            for m in range(len(means)):
                q = T_inv[:3, :3] @ means[m] + T_inv[:3, 3]
                gap = np.linalg.norm(np.maximum(np.maximum(lo - q, q - hi), 0.0))
                if gap <= sigmas * sigma[m]:
                    out[g, k] += opacity[m]
    return out
