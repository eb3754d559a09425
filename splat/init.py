"""Initialise Gaussians from posed depth (paper §3: 0.7 s instead of COLMAP's 11.6 s).

Every frame's valid depth is back-projected into the world, the clouds are fused on a voxel
grid whose edge is chosen to meet the Gaussian budget (open3d averages positions and
colours per voxel), and each surviving point becomes an isotropic Gaussian whose scale is
the mean distance to its nearest neighbours.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch

from robot_io.frame import Frame
from robot_io.geometry import backproject, fit_plane_ransac
from robot_io.progress import ProgressFn, no_progress
from splat.config import SplatConfig
from splat.scene import GaussianScene, rgb_to_sh_dc


def fuse_depth(
    frames: Sequence[Frame],
    *,
    stride: int = 2,
    depth_min_m: float = 0.05,
    depth_max_m: float = 8.0,
    progress: ProgressFn = no_progress,
) -> tuple[np.ndarray, np.ndarray]:
    """All frames' valid depth in the world: points [M,3] float64, colours [M,3] in [0,1]."""
    if len(frames) == 0:
        raise ValueError("initialise: no frames given")
    pts, cols = [], []
    for i, f in enumerate(frames):
        depth = np.where((f.depth >= depth_min_m) & (f.depth <= depth_max_m), f.depth, 0.0)
        p, uv = backproject(depth, f.K, f.T_world_cam, stride)
        pts.append(p)
        cols.append(f.rgb[uv[:, 1], uv[:, 0]].astype(np.float64) / 255.0)
        progress("init", i + 1, len(frames))
    p, c = np.concatenate(pts), np.concatenate(cols)
    if len(p) == 0:
        raise ValueError(
            f"initialise: none of the {len(frames)} frames has valid depth in "
            f"[{depth_min_m}, {depth_max_m}] m; check the depth scale and the depth images"
        )
    return p, c


Fuse = Callable[[float], tuple[np.ndarray, np.ndarray]]  # voxel edge [m] -> points, colours


def _fuse_to_budget(
    fuse: Fuse,
    points: np.ndarray,  # [M,3] what ``fuse`` fuses (for the extent and the count)
    max_points: int,
    min_voxel_m: float,
    seed: int,
    passes: int,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The fullest ``fuse(v)`` within ``max_points``: (points [K,3], colours [K,3], v). The
    edge starts from a surface-area estimate and grows (secant-like) for at most ``passes``
    more tries; a final seeded random pick trims any remainder."""
    # Points of a scan lie on surfaces: count ~ area / voxel^2, area ~ the two largest
    # bounding-box faces. Start just under that guess so one or two passes suffice.
    e = np.sort(points.max(0) - points.min(0))[::-1]
    area = max(e[0] * e[1], 1e-12)
    voxel = max(min_voxel_m, 0.8 * math.sqrt(area / max_points), 1e-6)
    p, c = fuse(voxel)
    best = None  # (count, voxel, points, colours): the fullest grid within the budget so far
    for _ in range(passes):
        n = len(p)
        if n <= max_points and (best is None or n > best[0]):
            best = (n, voxel, p, c)
        # Within 10 % of the budget, at the smallest allowed voxel, or every point kept (no
        # finer grid can hold more): good enough.
        if n <= max_points and (n >= 0.9 * max_points or voxel <= min_voxel_m or n == len(points)):
            break
        voxel = max(
            min_voxel_m, voxel * math.sqrt(n / max_points) * (1.02 if n > max_points else 1.0)
        )
        p, c = fuse(voxel)
    if best is not None:
        _, voxel, p, c = best
    if len(p) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(p), max_points, replace=False))
        p, c = p[keep], c[keep]
    return p, c, voxel


def _open3d_cloud(points: np.ndarray, colors: np.ndarray):  # [M,3], [M,3] -> PointCloud
    import open3d as o3d  # lazy: `import splat` must stay light

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(points)
    pcd.colors = o3d.utility.Vector3dVector(colors)
    return pcd


def voxel_fuse(
    points: np.ndarray,  # [M,3]
    colors: np.ndarray,  # [M,3]
    max_points: int,
    min_voxel_m: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Voxel-average points and colours to at most ``max_points``; returns (points [K,3],
    colours [K,3], voxel edge [m]). open3d averages positions and colours per voxel; the
    edge is searched by :func:`_fuse_to_budget`."""
    pcd = _open3d_cloud(points, colors)

    def fuse(v: float) -> tuple[np.ndarray, np.ndarray]:
        out = pcd.voxel_down_sample(v)
        return np.asarray(out.points), np.asarray(out.colors)

    return _fuse_to_budget(fuse, points, max_points, min_voxel_m, seed, passes=6)


def above_support(
    points: np.ndarray,  # [M,3]
    min_height_m: float,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
    plane_distance_m: float = 0.01,
    iterations: int = 200,
    seed: int = 0,
) -> np.ndarray:  # -> [M] bool
    """Points more than ``min_height_m`` above the dominant plane (the table): a seeded
    RANSAC fit on a 5k-point subsample, refined by least squares on its inliers and
    oriented so that ``up`` points away from it."""
    rng = np.random.default_rng(seed)
    fit = points if len(points) <= 5_000 else points[rng.integers(0, len(points), 5_000)]
    n, d = fit_plane_ransac(
        fit, plane_distance_m, iterations, rng, draw="batch", fallback=up, up=up
    )
    return points @ n + d > min_height_m


def voxel_fuse_split(
    points: np.ndarray,  # [M,3]
    colors: np.ndarray,  # [M,3]
    fine: np.ndarray,  # [M] bool: points fused on the finer grid
    max_points: int,
    ratio: float,
    min_voxel_m: float = 0.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`voxel_fuse` with two grids: the ``fine`` points on edge ``ratio·v``, the rest
    on ``v``, with ``v`` chosen so that both together meet the budget. Returns (points,
    colours, v); the fine points come first."""
    if ratio >= 1.0 or not fine.any() or fine.all():
        return voxel_fuse(points, colors, max_points, min_voxel_m, seed)
    f_pcd = _open3d_cloud(points[fine], colors[fine])
    c_pcd = _open3d_cloud(points[~fine], colors[~fine])

    def fuse(v: float) -> tuple[np.ndarray, np.ndarray]:
        a, b = f_pcd.voxel_down_sample(ratio * v), c_pcd.voxel_down_sample(v)
        return (
            np.concatenate([np.asarray(a.points), np.asarray(b.points)]),
            np.concatenate([np.asarray(a.colors), np.asarray(b.colors)]),
        )

    return _fuse_to_budget(fuse, points, max_points, min_voxel_m, seed, passes=8)


def knn_log_scales(points: np.ndarray, k: int = 3) -> np.ndarray:
    """log of the mean distance to the ``k`` nearest neighbours [M], clipped so that
    isolated points do not become huge blobs and duplicates do not vanish."""
    from scipy.spatial import cKDTree

    m = len(points)
    if m < 2:
        return np.full(m, math.log(0.01))
    k_eff = min(k, m - 1)
    dist, _ = cKDTree(points).query(points, k=k_eff + 1)
    d = dist[:, 1:].mean(axis=1)
    med = float(np.median(d[d > 0])) if np.any(d > 0) else 0.01
    return np.log(np.clip(d, 0.1 * med, 10.0 * med))


def initialise(
    frames: Sequence[Frame],
    config: SplatConfig = SplatConfig(),
    *,
    seed: int = 0,
    progress: ProgressFn = no_progress,
) -> GaussianScene:
    """A scene of at most ``config.max_gaussians`` Gaussians from ``frames``' depth.

    ``config.init == "random"`` places them uniformly in the depth cloud's bounding box
    with random colours instead (ablation). Raises ValueError when no frame has valid
    depth or nothing survives.
    """
    p, c = fuse_depth(
        frames,
        stride=config.init_stride,
        depth_min_m=config.depth_min_m,
        depth_max_m=config.depth_max_m,
        progress=progress,
    )
    if config.init == "random":
        rng = np.random.default_rng(seed)
        lo, hi = p.min(0), p.max(0)
        p = rng.uniform(lo, hi, size=(config.max_gaussians, 3))
        c = rng.uniform(0.0, 1.0, size=(config.max_gaussians, 3))
        voxel = float("nan")
    elif config.init_object_voxel_ratio < 1.0:
        fine = above_support(p, config.init_object_min_height_m, seed=seed)
        p, c, voxel = voxel_fuse_split(
            p, c, fine, config.max_gaussians, config.init_object_voxel_ratio,
            config.init_voxel_m, seed,
        )  # fmt: skip
    else:
        p, c, voxel = voxel_fuse(p, c, config.max_gaussians, config.init_voxel_m, seed)
    ok = np.isfinite(p).all(1) & np.isfinite(c).all(1)
    p, c = p[ok], c[ok]
    if len(p) == 0:
        raise ValueError("initialise: no Gaussians left after voxel fusion / filtering")
    n = len(p)
    log_s = knn_log_scales(p, config.init_knn)
    logit = math.log(config.init_opacity / (1.0 - config.init_opacity))
    scene = GaussianScene(
        means=torch.from_numpy(p.astype(np.float32)),
        log_scales=torch.from_numpy(np.repeat(log_s[:, None], 3, 1).astype(np.float32)),
        opacity_logits=torch.full((n,), logit),
        sh_dc=rgb_to_sh_dc(torch.from_numpy(c.astype(np.float32))),
        latent_dim=config.latent_dim,
        metadata={"init": {"method": config.init, "voxel_m": voxel, "frames": len(frames)}},
    )
    return scene
