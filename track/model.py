"""The tracked object's model: its surface rendered from its Gaussians, and which of it a
camera sees.

The model is the surface *rendered* from virtual cameras around the object
(:func:`model_surface`), not the Gaussian centres, which sit a few millimetres inside the
surface of an optimised scene: ICP and the settling search register the model to the live
depth (:mod:`track.icp`, :mod:`track.settle`). Visibility is occlusion-aware: a model point
counts where it is on the front of the model's own z-buffer and not behind what the live
depth shows in front of it (an occluder).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from robot_io.frame import Frame
from robot_io.geometry import backproject, look_at, project_points
from track.config import TrackConfig


def model_views(
    center: np.ndarray,  # [3] world
    radius_m: float,
    count: int,
) -> list[np.ndarray]:  # T_world_cam [4,4] each
    """Virtual cameras on a sphere around ``center`` looking at it: one from above, the
    rest in two rings (35° and 65° above the horizon); none from below (the support)."""
    dist = 4.0 * radius_m
    out = [look_at(center + np.array([0.0, 0.0, dist]), center, np.array([1.0, 0.0, 0.0]))]
    ring = count - 1
    for k in range(ring):
        elev = np.radians(35.0 if k % 2 == 0 else 65.0)
        az = 2 * np.pi * k / max(ring, 1)
        d = np.array([np.cos(az) * np.cos(elev), np.sin(az) * np.cos(elev), np.sin(elev)])
        out.append(look_at(center + dist * d, center))
    return out


def model_surface(
    scene,  # splat.scene.GaussianScene
    mask,  # [N] bool torch tensor: the object's Gaussians
    config: TrackConfig = TrackConfig(),
) -> np.ndarray:  # [P,3] world
    """The object's surface as its Gaussians render it: depth from ``icp.model_views``
    virtual ``icp.model_px``-square cameras around it, back-projected where the rendered
    alpha is at least ``icp.model_alpha`` (not the fuzzy silhouette), voxel-averaged to
    ``icp.model_voxel_m``."""
    from splat.render import render_object

    icp = config.icp
    means = scene.means[mask].detach().cpu().numpy().astype(np.float64)
    if len(means) == 0:
        return np.zeros((0, 3))
    lo, hi = np.quantile(means, 0.02, axis=0), np.quantile(means, 0.98, axis=0)
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.01)
    px = icp.model_px
    # The object (radius r at distance 4r) fills ~70 % of the view.
    f = px / 2 / np.tan(np.arcsin(1 / 4.0) * 1.4)
    K = np.array([[f, 0, (px - 1) / 2], [0, f, (px - 1) / 2], [0, 0, 1]])
    pts = []
    for T in model_views(center, radius, icp.model_views):
        alpha, depth = render_object(scene, mask, K, T, px, px)
        d = np.where(alpha >= icp.model_alpha, depth, 0.0)  # depth is alpha-normalised
        p, _ = backproject(d.astype(np.float32), K, T)
        pts.append(p)
    p = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(p) == 0:
        return p
    key = np.floor(p / icp.model_voxel_m).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv)
    return np.stack([np.bincount(inv, p[:, k]) / cnt for k in range(3)], 1)


def visible_model_points(
    p_world: np.ndarray,  # [N,3] the model at the predicted pose
    frame: Frame,
    config: TrackConfig = TrackConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # visible [N] bool, u [N], v [N]
    """Model points the camera of ``frame`` sees: on the front of the model's own z-buffer
    (``icp.cell_px`` cells) and not behind the live depth by more than ``icp.occluded_m``."""
    _, vis, u, v = _front_points(p_world, frame, config)
    return vis, u, v


def visible_fraction(
    p_world: np.ndarray,  # [N,3] the model at the predicted pose
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> float:
    """The share of the model's front (over all cameras) that no live surface hides: the
    model points :func:`visible_model_points` keeps, over those on the model's own front
    in the image (0 when it is in no image)."""
    n_front = n_vis = 0
    for f in frames:
        front, vis, _, _ = _front_points(p_world, f, config)
        n_front += int(front.sum())
        n_vis += int(vis.sum())
    return n_vis / n_front if n_front else 0.0


def visible_points(
    p_world: np.ndarray,  # [N,3] the model at some pose
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> np.ndarray:  # [S,3] the points some camera sees, thinned to icp.max_points
    """The model points any camera of ``frames`` sees (:func:`visible_model_points`)."""
    seen = np.zeros(len(p_world), bool)
    for f in frames:
        seen |= visible_model_points(p_world, f, config)[0]
    return thin(p_world[seen], config.icp.max_points)


def thin(p: np.ndarray, cap: int) -> np.ndarray:  # [N,3] -> [min(N, cap),3]
    """An even thinning (the model is voxel-ordered): ICP's cost is its nearest-neighbour
    queries, and a few hundred points pin six degrees of freedom."""
    if len(p) <= cap:
        return p
    return p[np.linspace(0, len(p) - 1, cap).round().astype(np.int64)]


def _front_points(
    p_world: np.ndarray, frame: Frame, config: TrackConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # front [N], visible [N], u, v
    icp = config.icp
    cell = icp.cell_px
    u, v, z, inside = project_points(p_world, frame.K, frame.T_world_cam, frame.width, frame.height)
    vis = np.zeros(len(p_world), bool)
    front_all = np.zeros(len(p_world), bool)
    i = np.nonzero(inside)[0]
    if len(i) == 0:
        return front_all, vis, u, v
    cw = (frame.width + cell - 1) // cell
    key = (v[i] // cell) * cw + (u[i] // cell)
    zbuf = np.full(cw * ((frame.height + cell - 1) // cell), np.inf)
    np.minimum.at(zbuf, key, z[i])
    front = z[i] <= zbuf[key] + icp.self_occlusion_m
    live = frame.depth[v[i], u[i]]
    unoccluded = (live > 0) & (z[i] <= live + icp.occluded_m)
    vis[i[front & unoccluded]] = True
    front_all[i[front]] = True
    return front_all, vis, u, v
