"""Synthetic test scenes: a mug (cylinder body + torus handle) on a table, as oriented points."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TABLE, BODY, HANDLE = 0, 1, 2


@dataclass(frozen=True)
class SyntheticScene:
    points: np.ndarray  # [N, 3] world, +z up, table top at z = 0
    normals: np.ndarray  # [N, 3] outward unit normals
    labels: np.ndarray  # [N] TABLE / BODY / HANDLE
    quats: np.ndarray  # [N, 4] wxyz of flat Gaussians whose shortest axis is the normal
    log_scales: np.ndarray  # [N, 3]


def _quats_from_normals(n: np.ndarray) -> np.ndarray:  # [N, 4] rotating +z onto n
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, n)
    s = np.linalg.norm(axis, axis=1)
    c = n @ z
    ang = np.arctan2(s, c)
    axis = np.where(s[:, None] > 1e-9, axis / np.maximum(s, 1e-12)[:, None], [1.0, 0.0, 0.0])
    return np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], 1)


def synthetic_mug(
    n_points: int = 5000,
    body_radius_m: float = 0.04,
    body_height_m: float = 0.10,
    handle_radius_m: float = 0.03,
    handle_tube_m: float = 0.007,
    table_half_m: float = 0.15,
    noise_m: float = 0.0,
    seed: int = 0,
) -> SyntheticScene:
    """A mug at the origin on a table; the handle ring lies in the x-z plane at +x."""
    rng = np.random.default_rng(seed)
    a_table = (2 * table_half_m) ** 2
    a_body = 2 * np.pi * body_radius_m * body_height_m + np.pi * body_radius_m**2
    a_handle = np.pi * handle_radius_m * 2 * np.pi * handle_tube_m
    # The table is sampled 4× sparser per area than the mug: the part matters more.
    w = np.array([a_table / 4, a_body, a_handle])
    n_table, n_body, n_handle = np.maximum((w / w.sum() * n_points).astype(int), 10)

    xy = rng.uniform(-table_half_m, table_half_m, (n_table * 2, 2))
    xy = xy[np.linalg.norm(xy, axis=1) > body_radius_m][:n_table]
    p_table = np.c_[xy, np.zeros(len(xy))]
    n_tab = np.tile([0.0, 0.0, 1.0], (len(xy), 1))

    n_side = int(n_body * 0.8)
    th = rng.uniform(0, 2 * np.pi, n_side)
    zz = rng.uniform(0.005, body_height_m, n_side)
    p_side = np.c_[body_radius_m * np.cos(th), body_radius_m * np.sin(th), zz]
    n_sd = np.c_[np.cos(th), np.sin(th), np.zeros(n_side)]
    n_top = n_body - n_side  # the rim-level disc stands for the (closed) top, facing up
    r = body_radius_m * np.sqrt(rng.uniform(0, 1, n_top))
    th = rng.uniform(0, 2 * np.pi, n_top)
    p_top = np.c_[r * np.cos(th), r * np.sin(th), np.full(n_top, body_height_m)]
    n_tp = np.tile([0.0, 0.0, 1.0], (n_top, 1))

    u = rng.uniform(-np.pi / 2, np.pi / 2, n_handle * 2)  # around the ring, outer half only
    v = rng.uniform(0, 2 * np.pi, n_handle * 2)
    centre = np.array([body_radius_m, 0.0, body_height_m / 2])
    ring = np.c_[np.cos(u), np.zeros_like(u), np.sin(u)]
    tube_n = np.cos(v)[:, None] * ring + np.sin(v)[:, None] * np.array([0.0, 1.0, 0.0])
    p_h = centre + handle_radius_m * ring + handle_tube_m * tube_n
    ok = p_h[:, 0] > body_radius_m + 0.002
    p_h, n_h = p_h[ok][:n_handle], tube_n[ok][:n_handle]

    pts = np.concatenate([p_table, p_side, p_top, p_h])
    nrm = np.concatenate([n_tab, n_sd, n_tp, n_h])
    labels = np.concatenate(
        [np.full(len(p_table), TABLE), np.full(n_side + n_top, BODY), np.full(len(p_h), HANDLE)]
    )
    if noise_m > 0:
        pts = pts + rng.normal(0, noise_m, pts.shape)
    log_scales = np.tile(np.log([0.003, 0.003, 0.0005]), (len(pts), 1))
    return SyntheticScene(pts, nrm, labels, _quats_from_normals(nrm), log_scales)


def synthetic_box(
    size_m: tuple[float, float, float] = (0.05, 0.05, 0.05),
    spacing_m: float = 0.004,
) -> tuple[np.ndarray, np.ndarray]:  # points [N, 3], outward normals [N, 3]
    """A box resting on z = 0 (no table), its faces sampled on a grid."""
    sx, sy, sz = size_m
    pts, nrm = [], []
    for axis, half in enumerate((sx / 2, sy / 2, sz / 2)):
        others = [k for k in range(3) if k != axis]
        size = np.array(size_m)
        g = [np.arange(-size[k] / 2, size[k] / 2 + 1e-9, spacing_m) for k in others]
        a, b = np.meshgrid(*g, indexing="ij")
        for sign in (-1.0, 1.0):
            p = np.zeros((a.size, 3))
            p[:, others[0]], p[:, others[1]], p[:, axis] = a.ravel(), b.ravel(), sign * half
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p)
            nrm.append(n)
    p = np.concatenate(pts) + np.array([0.0, 0.0, sz / 2])
    return p, np.concatenate(nrm)
