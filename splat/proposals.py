"""Geometric object proposals: clusters of Gaussians standing on the support plane.

No language model: the table is the dominant RANSAC plane, what stands on it (above the
plane, over the table's visible extent) is clustered by DBSCAN, and each cluster is offered
as a :class:`~splat.query.Selection` the operator can pick by clicking (scenes built without
features, or when no word fits).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from robot_io.geometry import fit_plane_ransac, median_spacing, over_footprint
from splat.query import Selection
from splat.scene import GaussianScene


@dataclass(frozen=True)
class ProposalConfig:
    """Configuration of :func:`propose_objects`."""

    plane_distance_m: float = 0.01
    """RANSAC inlier distance of the support plane."""
    plane_iterations: int = 1000
    """RANSAC iterations."""
    min_height_m: float = 0.01
    """Gaussians at least this far above the plane can belong to an object."""
    max_height_m: float = 0.5
    """...and at most this far (shelves, the robot's upper links are cut off)."""
    over_table_only: bool = True
    """Only what stands over the table counts: above the plane and inside the convex hull of
    its inliers (a robot's base, a shelf or the floor beside the table is no object on it)."""
    eps_m: float = 0.015
    """DBSCAN radius (the released code's object radius, as ``QueryConfig.object_eps_m``);
    raised to ``eps_spacing`` times the median spacing of the points above the plane."""
    eps_spacing: float = 3.5
    """Smallest DBSCAN radius in units of that spacing: a sparse scene's objects hold
    together, a dense one's neighbours stay apart."""
    min_samples: int = 10
    """DBSCAN core size."""
    min_gaussians: int = 30
    """Clusters smaller than this are not proposed."""
    min_opacity: float = 0.05
    """Nearly transparent Gaussians are ignored."""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """World up (+z by convention): which side of the plane is "above"."""


def propose_objects(
    scene: GaussianScene, config: ProposalConfig = ProposalConfig(), seed: int = 0
) -> list[Selection]:
    """Clusters of Gaussians standing on the support plane, largest first (for picking an
    object by clicking, without a language model). Never mutates the scene."""
    t0 = time.perf_counter()
    with torch.no_grad():
        pts_all = scene.means.detach().cpu().numpy().astype(np.float64)
        opaque = (scene.opacities.detach().cpu() >= config.min_opacity).numpy()
    cand = np.nonzero(opaque)[0]
    if len(cand) < 3:
        return []
    # Fit on a subsample: the plane is the dominant structure, and RANSAC cost scales with M.
    rng = np.random.default_rng(seed)
    fit_idx = cand if len(cand) <= 20_000 else rng.choice(cand, 20_000, replace=False)
    n, d = fit_plane_ransac(
        pts_all[fit_idx],
        config.plane_distance_m,
        config.plane_iterations,
        np.random.default_rng(seed),
        up=config.up,
    )
    height = pts_all[cand] @ n + d
    above = cand[(height >= config.min_height_m) & (height <= config.max_height_m)]
    if config.over_table_only and len(above):
        table = cand[np.abs(height) < config.plane_distance_m]
        above = above[over_footprint(pts_all[above], pts_all[table], n)]
    if len(above) == 0:
        return []
    pts = pts_all[above]
    from sklearn.cluster import DBSCAN

    eps = max(config.eps_m, config.eps_spacing * median_spacing(pts))
    labels = DBSCAN(eps=eps, min_samples=config.min_samples).fit_predict(pts)
    out = []
    for lab in np.unique(labels[labels >= 0]):
        members = above[labels == lab]
        if len(members) < config.min_gaussians:
            continue
        c = pts_all[members].mean(0)
        out.append(
            Selection(
                indices=torch.from_numpy(members).long(),
                scores=torch.ones(len(members)),
                reason=None,
                text=f"proposal {len(out)}",
                level="proposal",
                info={
                    "centroid_m": [round(float(v), 4) for v in c],
                    "height_m": round(float((pts_all[members] @ n + d).max()), 4),
                },
            )
        )
    out.sort(key=len, reverse=True)
    dt = time.perf_counter() - t0
    return [
        Selection(s.indices, s.scores, None, f"proposal {i}", "proposal", dt, s.info)
        for i, s in enumerate(out)
    ]
