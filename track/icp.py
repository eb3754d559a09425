"""Pose refinement against the live depth: the object's Gaussian centres, ICP'd onto what
the cameras see now.

The 2-D tracks give a motion that is only as good as the points behind it: LK windows that
straddle the static table bias the flow towards zero, and every re-sampling lifts new points
with the current (slightly wrong) pose, so a long turn falls behind by a fraction of itself.
The object's own Gaussians are an absolute reference that does not drift: after each trusted
step, the model (the object's surface at the reference pose, moved by the predicted motion)
is registered to the live depth of the object's region by point-to-plane
ICP with a robust (Tukey) loss, damped towards the prediction where the depth does not
constrain the pose (:func:`point_to_plane_icp`; held against ``open3d``'s ICP).

The model is the object's surface *rendered* from its Gaussians once, from virtual cameras
around it (:func:`model_surface`), not the Gaussian centres: the centres of an optimised
scene sit a few millimetres inside the surface (block of the sim scene: median 4 mm), and
ICP would pull that shrunken model towards the camera by as much.

Occlusion-aware on both sides:

- model points are kept where the camera could see them at the predicted pose: the front
  of a per-cell z-buffer of the model itself (not its far side) and not behind something
  the live depth shows in front of them (an occluder);
- live points are taken only inside the (dilated) footprint of the visible model points and
  within ``icp_target_dist_m`` of the predicted model, so the table around the object and an
  occluder in front of it do not pull on it.

A refinement that too few points support (fitness), or that corrects the prediction by more
than a bound, is not applied: the caller keeps the prediction and says why.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_io.frame import Frame
from robot_io.geometry import backproject, project_points
from track.config import TrackConfig


@dataclass(frozen=True)
class IcpResult:
    """One refinement: the refined motion and how well the live depth supports it."""

    T: np.ndarray  # [4,4] refined total motion (world -> world), = T_pred if not accepted
    T_correction: np.ndarray  # [4,4] world -> world, applied on top of the prediction
    fitness: float  # fraction of visible model points with a live match within max distance
    rmse_m: float  # RMS point-to-point distance of the matched pairs [m]
    correction_m: float  # how far the correction moves the model's centroid [m]
    source_points: int  # visible model points
    target_points: int  # live points in the object's region
    accepted: bool
    reason: str  # why not accepted ("" when accepted)
    seconds: float

    @property
    def correction_deg(self) -> float:
        c = np.clip((np.trace(self.T_correction[:3, :3]) - 1) / 2, -1.0, 1.0)
        return float(np.degrees(np.arccos(c)))


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:  # [4,4], [N,3] -> [N,3]
    return p @ T[:3, :3].T + T[:3, 3]


def model_views(
    center: np.ndarray,  # [3] world
    radius_m: float,
    count: int,
) -> list[np.ndarray]:  # T_world_cam [4,4] each
    """Virtual cameras on a sphere around ``center`` looking at it: one from above, the
    rest in two rings (35° and 65° above the horizon); none from below (the support)."""
    from robot_io.geometry import look_at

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
    """The object's surface as its Gaussians render it: depth from ``icp_model_views``
    virtual ``icp_model_px``-square cameras around it, back-projected where the rendered
    alpha is at least ``icp_model_alpha`` (not the fuzzy silhouette), voxel-averaged to
    ``icp_model_voxel_m``."""
    from splat.render import render_object

    means = scene.means[mask].detach().cpu().numpy().astype(np.float64)
    if len(means) == 0:
        return np.zeros((0, 3))
    lo, hi = np.quantile(means, 0.02, axis=0), np.quantile(means, 0.98, axis=0)
    center = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.01)
    px = config.icp_model_px
    # The object (radius r at distance 4r) fills ~70 % of the view.
    f = px / 2 / np.tan(np.arcsin(1 / 4.0) * 1.4)
    K = np.array([[f, 0, (px - 1) / 2], [0, f, (px - 1) / 2], [0, 0, 1]])
    pts = []
    for T in model_views(center, radius, config.icp_model_views):
        alpha, depth = render_object(scene, mask, K, T, px, px)
        d = np.where(alpha >= config.icp_model_alpha, depth, 0.0)  # depth is alpha-normalised
        p, _ = backproject(d.astype(np.float32), K, T)
        pts.append(p)
    p = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(p) == 0:
        return p
    key = np.floor(p / config.icp_model_voxel_m).astype(np.int64)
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
    (``icp_cell_px`` cells) and not behind the live depth by more than ``icp_occluded_m``."""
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


def _front_points(
    p_world: np.ndarray, frame: Frame, config: TrackConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # front [N], visible [N], u, v
    cell = config.icp_cell_px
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
    front = z[i] <= zbuf[key] + config.icp_self_occlusion_m
    live = frame.depth[v[i], u[i]]
    unoccluded = (live > 0) & (z[i] <= live + config.icp_occluded_m)
    vis[i[front & unoccluded]] = True
    front_all[i[front]] = True
    return front_all, vis, u, v


def region_points(
    frame: Frame,
    u: np.ndarray,  # [K] int pixel columns of the visible model points
    v: np.ndarray,  # [K] int pixel rows
    config: TrackConfig = TrackConfig(),
) -> np.ndarray:  # [M,3] world
    """Live depth points inside the dilated footprint of the projected model points."""
    import cv2

    h, w = frame.depth.shape
    if len(u) == 0:
        return np.zeros((0, 3))
    foot = np.zeros((h, w), np.uint8)
    foot[v, u] = 1
    k = 2 * config.icp_dilate_px + 1
    foot = cv2.dilate(foot, np.ones((k, k), np.uint8))
    depth = np.where(foot > 0, frame.depth, 0.0).astype(np.float32)
    depth[(depth < config.depth_min_m) | (depth > config.depth_max_m)] = 0.0
    p, _ = backproject(depth, frame.K, frame.T_world_cam, config.icp_stride_px)
    return p


def gather(
    model_ref: np.ndarray,  # [N,3] the object's Gaussian centres at the reference pose
    T_pred: np.ndarray,  # [4,4] predicted total motion
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> tuple[np.ndarray, np.ndarray]:  # source [S,3] (visible model, predicted), target [M,3]
    """The two clouds ICP registers, all cameras stacked (world frame)."""
    from scipy.spatial import cKDTree

    pred = transform(T_pred, np.asarray(model_ref, np.float64))
    seen = np.zeros(len(pred), bool)
    targets = []
    for f in frames:
        vis, u, v = visible_model_points(pred, f, config)
        seen |= vis
        targets.append(region_points(f, u[vis], v[vis], config))
    target = np.concatenate(targets) if targets else np.zeros((0, 3))
    if len(target) and len(pred):
        d, _ = cKDTree(pred).query(target, distance_upper_bound=config.icp_target_dist_m)
        target = target[np.isfinite(d)]
    cap = config.icp_max_points
    return _thin(pred[seen], cap), _thin(target, 2 * cap)


def _thin(p: np.ndarray, cap: int) -> np.ndarray:  # [N,3] -> [min(N, cap),3]
    """An even thinning (the model is voxel-ordered): ICP's cost is its nearest-neighbour
    queries, and a few hundred points pin six degrees of freedom."""
    if len(p) <= cap:
        return p
    return p[np.linspace(0, len(p) - 1, cap).round().astype(np.int64)]


def point_to_plane_icp(
    source: np.ndarray,  # [S,3]
    target: np.ndarray,  # [M,3]
    config: TrackConfig = TrackConfig(),
    anchors: tuple[np.ndarray, np.ndarray] | None = None,  # ([A,3] from, [A,3] to)
    *,
    prepared: tuple[object, np.ndarray] | None = None,  # target's (cKDTree, [M,3] normals)
) -> tuple[np.ndarray, float, float]:  # T [4,4] (target ≈ T source), fitness, rmse [m]
    """Robust point-to-plane ICP from the identity: nearest neighbours within
    ``icp_max_corr_m``, Tukey-weighted Gauss-Newton on the linearised point-to-plane error,
    each increment damped by ``icp_damping`` x the largest curvature.

    ``anchors`` (the tracked 3-D correspondences, moved by the same prediction as
    ``source``) join the same least squares as point-to-point terms of weight
    ``icp_track_weight``: the depth decides where the surface pins the pose down, the tracks
    where it does not (a flat face slides in its plane, a drawer front along itself). The
    damping is the last prior on the prediction, for directions neither constrains.
    ``open3d``'s ICP has neither (see :func:`point_to_plane_icp_open3d`, which agrees where
    the geometry is well posed).
    """
    from scipy.spatial.transform import Rotation

    source = np.asarray(source, np.float64)
    target = np.asarray(target, np.float64)
    tree, n = prepared if prepared is not None else prepare_target(target, config)
    # Centred at the source, rotations scaled by its size: the curvature's eigenvalues
    # compare turns and shifts in one unit.
    c = source.mean(0)
    L = max(float(np.sqrt(((source - c) ** 2).sum(1).mean())), 1e-3)
    T = np.eye(4)
    k = config.icp_tukey_m
    for _ in range(config.icp_iterations):
        p = transform(T, source)
        d, j = tree.query(p, distance_upper_bound=config.icp_max_corr_m)
        ok = np.isfinite(d)
        if ok.sum() < 6:
            break
        p, q, nn = p[ok] - c, target[j[ok]] - c, n[j[ok]]
        r = ((p - q) * nn).sum(1)
        w = np.where(np.abs(r) < k, (1 - (r / k) ** 2) ** 2, 0.0)
        J = np.concatenate([np.cross(p, nn) / L, nn], 1)  # d r / d (omega L, t)
        A = (J * w[:, None]).T @ J
        b = -(J * w[:, None]).T @ r
        if anchors is not None and len(anchors[0]):
            a = transform(T, anchors[0]) - c  # [A,3]
            ra = (a - (anchors[1] - c)).reshape(-1)  # [3A]
            # d (R a + t) / d omega = -[a]x, per axis.
            Ja = np.zeros((len(a), 3, 6))
            Ja[:, :, :3] = -_skew(a) / L
            Ja[:, :, 3:] = np.eye(3)
            Ja = Ja.reshape(-1, 6)
            A = A + config.icp_track_weight * Ja.T @ Ja
            b = b - config.icp_track_weight * Ja.T @ ra
        lam = config.icp_damping * max(float(np.linalg.eigvalsh(A)[-1]), 1e-12)
        x = np.linalg.solve(A + lam * np.eye(6), b)
        dT = np.eye(4)
        dT[:3, :3] = Rotation.from_rotvec(x[:3] / L).as_matrix()
        # About the centroid: p' = R (p - c) + c + t.
        dT[:3, 3] = c + x[3:] - dT[:3, :3] @ c
        T = dT @ T
        if np.linalg.norm(x) < 1e-5:  # < 10 µm and ~10 µrad x size
            break
    d, _ = tree.query(transform(T, source), distance_upper_bound=config.icp_max_corr_m)
    ok = np.isfinite(d)
    fitness = float(ok.mean()) if len(d) else 0.0
    rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else 0.0
    return T, fitness, rmse


def prepare_target(
    target: np.ndarray,  # [M,3]
    config: TrackConfig = TrackConfig(),
) -> tuple[object, np.ndarray]:  # (cKDTree over target, [M,3] normals)
    """What :func:`point_to_plane_icp` needs of its target, for registering many sources
    to one target."""
    from scipy.spatial import cKDTree

    target = np.asarray(target, np.float64)
    return cKDTree(target), pca_normals(target, config.icp_normal_radius_m)


def _skew(a: np.ndarray) -> np.ndarray:  # [A,3] -> [A,3,3]: [a]x b = a x b
    z = np.zeros(len(a))
    return np.stack(
        [
            np.stack([z, -a[:, 2], a[:, 1]], 1),
            np.stack([a[:, 2], z, -a[:, 0]], 1),
            np.stack([-a[:, 1], a[:, 0], z], 1),
        ],
        1,
    )


def pca_normals(p: np.ndarray, radius_m: float, max_nn: int = 16) -> np.ndarray:  # [M,3]
    """Unit normals: the smallest principal axis of each point's neighbourhood (at most
    ``max_nn`` neighbours within ``radius_m``, as open3d's hybrid search)."""
    from scipy.spatial import cKDTree

    d, idx = cKDTree(p).query(p, k=min(max_nn, len(p)))
    nb = p[idx]  # [M,k,3]
    near = (d <= radius_m)[..., None]
    cnt = np.maximum(near.sum(1), 1)
    mu = (nb * near).sum(1) / cnt
    x = (nb - mu[:, None]) * near
    cov = np.einsum("mki,mkj->mij", x, x)
    _, vec = np.linalg.eigh(cov)
    return vec[:, :, 0]


def point_to_plane_icp_open3d(
    source: np.ndarray,  # [S,3]
    target: np.ndarray,  # [M,3]
    config: TrackConfig = TrackConfig(),
) -> tuple[np.ndarray, float, float]:  # T [4,4], fitness, rmse [m]
    """The same registration with ``open3d.pipelines.registration`` (Tukey point-to-plane,
    undamped): the library twin :func:`point_to_plane_icp` is tested against."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(source)))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(target)))
    dst.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=config.icp_normal_radius_m, max_nn=16)
    )
    res = reg.registration_icp(
        src,
        dst,
        config.icp_max_corr_m,
        np.eye(4),
        reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=config.icp_tukey_m)),
        reg.ICPConvergenceCriteria(
            relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=config.icp_iterations
        ),
    )
    return np.asarray(res.transformation).copy(), float(res.fitness), float(res.inlier_rmse)


def refine_pose(
    model_ref: np.ndarray,  # [N,3] the object's Gaussian centres at the reference pose
    T_pred: np.ndarray,  # [4,4] predicted total motion (world -> world)
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
    tracks: tuple[np.ndarray, np.ndarray] | None = None,  # ([A,3] ref pose, [A,3] now)
) -> IcpResult:
    """``T_pred`` refined against the live depth of ``frames`` (module docstring), jointly
    with the trusted tracked correspondences ``tracks`` when given."""
    t0 = time.perf_counter()
    T_pred = np.asarray(T_pred, np.float64)
    source, target = gather(model_ref, T_pred, frames, config)

    def result(T_c: np.ndarray, fit: float, rmse: float, reason: str) -> IcpResult:
        ok = not reason
        # Measured at the model, not at the world origin (a small turn about a far origin
        # reads as a large translation).
        c = source.mean(0) if len(source) else np.zeros(3)
        return IcpResult(
            T=(T_c @ T_pred) if ok else T_pred.copy(),
            T_correction=T_c,
            fitness=fit,
            rmse_m=rmse,
            correction_m=float(np.linalg.norm(transform(T_c, c[None])[0] - c)),
            source_points=len(source),
            target_points=len(target),
            accepted=ok,
            reason=reason,
            seconds=time.perf_counter() - t0,
        )

    need = config.icp_min_points
    if len(source) < need or len(target) < need:
        why = f"too few points (model {len(source)}, live {len(target)} < {need})"
        return result(np.eye(4), 0.0, 0.0, why)
    anchors = None
    if tracks is not None and config.icp_track_weight > 0:
        anchors = (transform(T_pred, np.asarray(tracks[0], np.float64)), tracks[1])
    T_c, fit, rmse = point_to_plane_icp(source, target, config, anchors)
    out = result(T_c, fit, rmse, "")
    if fit < config.icp_min_fitness:
        return result(T_c, fit, rmse, f"fitness {fit:.2f} < {config.icp_min_fitness:.2f}")
    if out.correction_deg > config.icp_max_correction_deg:
        why = f"correction {out.correction_deg:.1f}° > {config.icp_max_correction_deg}°"
        return result(T_c, fit, rmse, why)
    if out.correction_m > config.icp_max_correction_m:
        return result(
            T_c,
            fit,
            rmse,
            f"correction {out.correction_m * 100:.1f} cm > {config.icp_max_correction_m * 100} cm",
        )
    return out


@dataclass(frozen=True)
class YawSearch:
    """A search over turns about the vertical (:func:`search_yaw`)."""

    T: np.ndarray  # [4,4] the best-scoring total motion (= T_now when not accepted)
    yaw_deg: float  # the best hypothesis' turn from T_now about the vertical [deg]
    score: float  # its score (:func:`pose_score`)
    score_now: float  # the score of T_now (refined as the turns are)
    fitness: float  # the best turn's fitness (:func:`pose_score`)
    changed: float  # fraction of the surface the best turn moves settle_changed_m off it
    accepted: bool
    reason: str  # why not accepted ("" when accepted)
    seconds: float

    def summary(self) -> dict[str, object]:
        """The figures a status line or a JSON report shows."""
        return {
            "accepted": self.accepted,
            "turn_deg": round(self.yaw_deg, 1),
            "score": round(self.score, 3),
            "score_before": round(self.score_now, 3),
            "reason": self.reason,
            "seconds": round(self.seconds, 3),
        }


def live_region(
    p_model: np.ndarray,  # [N,3] the model at the current pose (world)
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> np.ndarray:  # [M,3] world
    """Live depth points where the object could be after any turn about the vertical: in
    the upright cylinder the model sweeps, grown by ``icp_max_corr_m``, above its lowest
    point (the support) by ``icp_max_corr_m``."""
    c = p_model.mean(0)
    r = float(np.linalg.norm(p_model[:, :2] - c[:2], axis=1).max()) + config.icp_max_corr_m
    z0 = float(p_model[:, 2].min()) + config.icp_max_corr_m
    z1 = float(p_model[:, 2].max()) + config.icp_max_corr_m
    out = []
    for f in frames:
        p, _ = backproject(f.depth, f.K, f.T_world_cam, config.icp_stride_px)
        keep = (np.linalg.norm(p[:, :2] - c[:2], axis=1) < r) & (p[:, 2] > z0) & (p[:, 2] < z1)
        out.append(p[keep])
    return np.concatenate(out) if out else np.zeros((0, 3))


def pose_score(
    model_ref: np.ndarray,  # [N,3] the object's surface at the reference pose
    T: np.ndarray,  # [4,4] total motion to score
    frames: Sequence[Frame],
    live: np.ndarray,  # [M,3] the live points to explain (:func:`live_region`)
    config: TrackConfig = TrackConfig(),
    live_tree: object | None = None,  # cKDTree over ``live``, when the caller has one
) -> tuple[float, float]:  # (score in [-1, 1], fitness in [0, 1])
    """How well the model at ``T`` explains what the cameras see. The score: the fraction
    of ``live`` within ``icp_max_corr_m`` of a visible model point, less the fraction of
    visible model points the cameras see through (in front of the live depth by more than
    that). Both halves are needed: a handle turned behind the body is not seen through,
    and a handle turned out into the open is not in the live points. The fitness: the
    fraction of visible model points with a live point that near (a pose off the object
    explains little of the model, however much clutter the live points hold)."""
    from scipy.spatial import cKDTree

    tol = config.icp_max_corr_m
    pred = transform(T, np.asarray(model_ref, np.float64))
    visible, through = [], 0
    for f in frames:
        vis, u, v = visible_model_points(pred, f, config)
        i = np.nonzero(vis)[0]
        if len(i) == 0:
            continue
        z_live = f.depth[v[i], u[i]].astype(np.float64)
        p_cam = transform(np.linalg.inv(f.T_world_cam), pred[i])
        valid = (z_live >= config.depth_min_m) & (z_live <= config.depth_max_m)
        through += int((valid & (p_cam[:, 2] < z_live - tol)).sum())
        visible.append(pred[i])
    if not visible or len(live) == 0:
        return -1.0, 0.0
    seen = np.concatenate(visible)
    d, _ = cKDTree(seen).query(live, distance_upper_bound=tol)
    tree = live_tree if live_tree is not None else cKDTree(live)
    d_model, _ = tree.query(seen, distance_upper_bound=tol)
    return float(np.isfinite(d).mean()) - through / len(seen), float(np.isfinite(d_model).mean())


def _visible(
    p_world: np.ndarray,  # [N,3]
    frames: Sequence[Frame],
    config: TrackConfig,
) -> np.ndarray:  # [S,3] the points some camera sees, thinned to icp_max_points
    seen = np.zeros(len(p_world), bool)
    for f in frames:
        seen |= visible_model_points(p_world, f, config)[0]
    return _thin(p_world[seen], config.icp_max_points)


def search_yaw(
    model_ref: np.ndarray,  # [N,3] the object's surface at the reference pose
    T_now: np.ndarray,  # [4,4] the current total motion
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> YawSearch:
    """Turn the model about the vertical through its centre in ``settle_yaw_steps`` even
    steps, refine each turn by a short ICP, and score every result against the live depth
    (:func:`pose_score`); the best is accepted only when it turns the object at least
    ``settle_min_turn_deg``, scores ``settle_min_gain`` better than ``T_now`` (refined the
    same way), matches ``settle_min_fitness`` of its visible points and moves
    ``settle_min_changed`` of the surface (``YawSearch.reason`` says which failed).

    Why: a uniformly coloured mug gives the 2-D tracker nothing that turns with it, and
    ICP from one step to the next catches only part of each step, so after a 180° turn the
    pose can be far off although every step looked plausible. Only the handle tells the
    turn, and a search over the whole circle finds where it is now, as long as a camera
    sees it."""
    from dataclasses import replace as dc_replace

    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    t0 = time.perf_counter()
    T_now = np.asarray(T_now, np.float64)
    model_ref = np.asarray(model_ref, np.float64)
    p_now = transform(T_now, model_ref)
    live = live_region(p_now, frames, config)
    k = config.settle_yaw_steps
    # Coarse to fine: a turn about the model's centroid, not the body's axis, also shifts
    # the body (a mug's handle pulls the centroid off its axis by 1-2 cm).
    coarse = dc_replace(
        config,
        icp_iterations=config.settle_icp_iterations,
        icp_max_corr_m=3 * config.icp_max_corr_m,
        icp_tukey_m=3 * config.icp_tukey_m,
    )
    fine = dc_replace(config, icp_iterations=2 * config.settle_icp_iterations)
    c = p_now.mean(0)
    prepared = prepare_target(live, config) if len(live) >= config.icp_min_points else None

    def refine(T_h: np.ndarray, cfg: TrackConfig) -> np.ndarray:
        source = _visible(transform(T_h, model_ref), frames, cfg)
        if prepared is None or len(source) < cfg.icp_min_points:
            return T_h
        T_c, _, _ = point_to_plane_icp(source, live, cfg, prepared=prepared)
        return T_c @ T_h

    def scored(T_h: np.ndarray) -> tuple[float, float]:
        tree = prepared[0] if prepared is not None else None
        return pose_score(model_ref, T_h, frames, live, config, tree)

    tried = []  # (score, fitness, T): the current pose first, then the turns
    for yaw in np.arange(k) * (360.0 / k):
        R = Rotation.from_euler("z", yaw, degrees=True).as_matrix()
        T_turn = np.eye(4)
        T_turn[:3, :3], T_turn[:3, 3] = R, c - R @ c
        T_h = refine(T_turn @ T_now, coarse)
        tried.append((*scored(T_h), T_h))
    scores = [t[0] for t in tried]
    # The current pose and the best few coarse turns are refined finely and scored again:
    # the current one the same way as the others, so that the comparison is fair (the
    # reconstruction matches the live depth best a little off the true pose).
    finals = {}
    for i in dict.fromkeys([0, *(np.argsort(scores[1:])[::-1][: config.settle_refine_best] + 1)]):
        T_h = refine(tried[i][2], fine)
        finals[int(i)] = (*scored(T_h), T_h)
    score_now = finals[0][0]
    i_best = max((i for i in finals if i), key=lambda i: finals[i][0], default=0)
    score, fitness, T_best = finals[i_best]
    step = T_best @ np.linalg.inv(T_now)
    yaw_deg = float(np.degrees(np.arctan2(step[1, 0], step[0, 0])))
    gain = config.settle_min_gain
    # A symmetric object (a block turned by 90° or 180°) fits the depth as well turned:
    # then the two fits cover the same surface, and which one is right is unknowable. A
    # mug's turn moves its handle well off the surface it had.
    d, _ = cKDTree(p_now).query(transform(T_best, model_ref))
    changed = float((d > config.settle_changed_m).mean()) if len(d) else 0.0
    reason = ""
    if prepared is None:
        reason = f"too few live points ({len(live)} < {config.icp_min_points})"
    elif abs(yaw_deg) < config.settle_min_turn_deg:
        reason = f"the best turn is {yaw_deg:.0f}°, under {config.settle_min_turn_deg:.0f}°"
    elif score < score_now + gain:
        reason = f"no turn scores {gain:.2f} better ({score:.2f} against {score_now:.2f})"
    elif fitness < config.settle_min_fitness:
        reason = f"the best turn's fitness {fitness:.2f} < {config.settle_min_fitness:.2f}"
    elif changed < config.settle_min_changed:
        reason = (
            f"the object looks the same turned by {yaw_deg:.0f}° (only {changed:.1%} of its "
            f"surface moves more than {config.settle_changed_m * 100:g} cm)"
        )
    return YawSearch(
        T=T_best.copy() if not reason else T_now.copy(),
        yaw_deg=yaw_deg,
        score=score,
        score_now=score_now,
        fitness=fitness,
        changed=changed,
        accepted=not reason,
        reason=reason,
        seconds=time.perf_counter() - t0,
    )
