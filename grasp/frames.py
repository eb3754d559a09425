"""Local surface frames at sampled points and the hand orientations built on them.

At a sample p, ``M(p) = Σ n nᵀ`` over the part normals within a radius (GPG / GPD): the
eigenvector of the largest eigenvalue is the surface normal, that of the smallest the
principal curvature axis (along which normals change least, e.g. a handle's long axis).
The hand closes across that axis: grasp x = curvature axis ``a``; the approach turns about
``a`` from -normal by φ. With ``e1 = -n`` and ``e2 = a × e1``:
``z(φ) = cos φ e1 + sin φ e2``, ``y(φ) = sin φ e1 - cos φ e2``, ``x = a`` (right-handed).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

# A fixed direction that orients the curvature axis reproducibly (its sign is arbitrary).
_AXIS_REF = np.array([0.5773, 0.5774, 0.5775])


def canonical_frames(
    M: np.ndarray,  # [S, 3, 3] Σ n nᵀ per sample
    sample_normals: np.ndarray,  # [S, 3] the samples' own (oriented) normals
) -> np.ndarray:  # [S, 3, 3] rows: a (curvature axis), e1 = -normal, e2 = a × e1
    """Hand bases from the normal-covariance matrices, with reproducible signs."""
    _, vec = np.linalg.eigh(M)
    n = vec[:, :, 2]
    a = vec[:, :, 0]
    flip = np.einsum("ij,ij->i", n, sample_normals) < 0
    n[flip] *= -1.0
    a[(a @ _AXIS_REF) < 0] *= -1.0
    e1 = -n
    e2 = np.cross(a, e1)
    return np.stack([a, e1, e2], axis=1)


def normal_covariances(
    points: np.ndarray,  # [M, 3] part points
    normals: np.ndarray,  # [M, 3]
    centres: np.ndarray,  # [S, 3]
    radius_m: float,
    tree: cKDTree | None = None,
) -> np.ndarray:  # [S, 3, 3]
    """``Σ n nᵀ`` over the points within ``radius_m`` of each centre (vectorised)."""
    tree = cKDTree(points) if tree is None else tree
    lists = tree.query_ball_point(centres, radius_m)
    lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    if lens.sum() == 0:
        return np.zeros((len(centres), 3, 3))
    idx = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists])
    owner = np.repeat(np.arange(len(centres)), lens)
    n = normals[idx]
    outer = (n[:, :, None] * n[:, None, :]).reshape(-1, 9)
    M = np.stack(
        [np.bincount(owner, weights=outer[:, k], minlength=len(centres)) for k in range(9)],
        axis=1,
    )
    return M.reshape(-1, 3, 3)


def hand_axes(
    basis: np.ndarray,  # [S, 3, 3] rows a, e1, e2
    phis: np.ndarray,  # [O]
) -> np.ndarray:  # [S, O, 3, 3] rotation matrices R_world_grasp (columns x, y, z)
    """Grasp orientations for each sample and rotation φ about the curvature axis."""
    a, e1, e2 = basis[:, 0], basis[:, 1], basis[:, 2]
    c, s = np.cos(phis)[None, :, None], np.sin(phis)[None, :, None]
    z = c * e1[:, None] + s * e2[:, None]
    y = s * e1[:, None] - c * e2[:, None]
    x = np.broadcast_to(a[:, None], z.shape)
    return np.stack([x, y, z], axis=-1)


def orientation_angles(num_orientations: int) -> np.ndarray:  # [O]
    """Rotations about the curvature axis, evenly over [-90°, 90°] (0 alone when O = 1)."""
    if num_orientations == 1:
        return np.zeros(1)
    return np.linspace(-np.pi / 2, np.pi / 2, num_orientations)


def placement_offsets(num_placements: int, opening_m: float) -> np.ndarray:  # [P]
    """Hand centre offsets along the closing axis, evenly inside the open fingers."""
    return np.linspace(-opening_m / 2, opening_m / 2, num_placements + 2)[1:-1]
