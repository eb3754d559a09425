"""Lift tracked 2-D points to 3-D with the live depth, and drop the ones not to trust.

A point is dropped when its depth is missing or out of range, when it sits on a depth edge
(a sub-pixel 2-D error there is a large 3-D one), when it jumped more than a bound since the
last step, or when it lies outside the largest DBSCAN cluster (points that slid off the
object onto the table or onto an occluder form their own small groups).
"""

from __future__ import annotations

import numpy as np

from track.config import TrackConfig


def lift_points(
    uv: np.ndarray,  # [M,2] (u, v) [px]
    depth: np.ndarray,  # [H,W] float32 [m], 0 = invalid
    K: np.ndarray,  # [3,3]
    T_world_cam: np.ndarray,  # [4,4]
    config: TrackConfig = TrackConfig(),
) -> tuple[np.ndarray, np.ndarray]:  # p_world [M,3] float64, valid [M] bool
    """World points of pixels ``uv`` read from ``depth`` (nearest pixel), and which are valid."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    m = len(uv)
    h, w = depth.shape
    finite = np.isfinite(uv).all(1)
    u = np.floor(np.where(finite, uv[:, 0], -1) + 0.5).astype(np.int64)
    v = np.floor(np.where(finite, uv[:, 1], -1) + 0.5).astype(np.int64)
    inside = finite & (u >= 1) & (u < w - 1) & (v >= 1) & (v < h - 1)
    uc, vc = np.where(inside, u, 1), np.where(inside, v, 1)
    z = depth[vc, uc].astype(np.float64)
    valid = inside & np.isfinite(z) & (z >= config.depth_min_m) & (z <= config.depth_max_m)
    # 3x3 neighbourhood span: invalid (0) neighbours count as an edge too.
    nb = np.stack([depth[vc + dv, uc + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], 1)
    nb = nb.astype(np.float64)
    span = np.where((nb > 0).all(1), nb.max(1) - nb.min(1), np.inf)
    valid &= span <= config.depth_edge_m
    x = (uv[:, 0] - K[0, 2]) * z / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) * z / K[1, 1]
    p_cam = np.stack([x, y, z], 1)
    p_world = p_cam @ np.asarray(T_world_cam)[:3, :3].T + np.asarray(T_world_cam)[:3, 3]
    p_world[~valid] = np.nan
    return p_world.reshape(m, 3), valid


def largest_cluster(
    p: np.ndarray,  # [M,3] [m]
    eps_m: float,
    min_samples: int,
) -> np.ndarray:  # [M] bool
    """Members of the largest DBSCAN cluster of ``p`` (all False when there is none).

    DBSCAN on a k-d tree: core points have at least ``min_samples`` neighbours within
    ``eps_m`` (themselves included), clusters are the connected core points plus the border
    points within ``eps_m`` of them. The same clusters as ``sklearn.cluster.DBSCAN``, without
    its ~40 ms of per-call overhead, which alone would cap tracking near 20 Hz.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    m = len(p)
    if m < min_samples or m == 0:
        return np.zeros(m, bool)
    pairs = cKDTree(p).query_pairs(eps_m, output_type="ndarray")  # [E,2] i < j
    counts = np.bincount(pairs.ravel(), minlength=m) + 1
    core = counts >= min_samples
    if not core.any():
        return np.zeros(m, bool)
    cc = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]]
    graph = coo_matrix((np.ones(len(cc)), (cc[:, 0], cc[:, 1])), shape=(m, m))
    _, comp = connected_components(graph, directed=False)
    label = np.where(core, comp, -1)
    # Border points join the cluster of a core neighbour (any one, as DBSCAN does).
    i, j = pairs[:, 0], pairs[:, 1]
    a = ~core[i] & core[j]
    label[i[a]] = comp[j[a]]
    b = core[i] & ~core[j]
    label[j[b]] = comp[i[b]]
    if (label >= 0).sum() == 0:
        return np.zeros(m, bool)
    best = np.bincount(label[label >= 0]).argmax()
    return label == best


def filter_points(
    p_cur: np.ndarray,  # [M,3] world [m] now (nan where invalid)
    valid: np.ndarray,  # [M] bool
    p_prev: np.ndarray | None = None,  # [M,3] world [m] at the last step (nan = unknown)
    config: TrackConfig = TrackConfig(),
) -> np.ndarray:  # [M] bool
    """Keep valid points that moved less than ``max_step_m`` since ``p_prev`` (when known)
    and lie in the largest DBSCAN cluster of the survivors."""
    keep = np.asarray(valid, bool).copy()
    if p_prev is not None:
        step = np.linalg.norm(p_cur - p_prev, axis=1)
        known = np.isfinite(step)
        keep &= ~known | (step <= config.max_step_m)
    idx = np.nonzero(keep)[0]
    if len(idx) == 0:
        return keep
    in_cluster = largest_cluster(p_cur[idx], config.dbscan_eps_m, config.dbscan_min_samples)
    keep[idx[~in_cluster]] = False
    return keep
