"""Pose refinement against the live depth: the object's model, ICP'd onto what the cameras
see now.

The 2-D tracks give a motion only as good as the points behind it (LK windows straddling the
static table bias the flow towards zero; each re-sampling lifts new points with the current,
slightly wrong pose), so a long turn falls behind by a fraction of itself. The object's model
(:mod:`track.model`) is an absolute reference that does not drift: after each trusted step it
is moved by the predicted motion and registered to the live depth of the object's region by
point-to-plane ICP with a robust (Tukey) loss, damped towards the prediction where the depth
does not constrain the pose (:func:`point_to_plane_icp`; held against ``open3d``'s ICP,
:func:`point_to_plane_icp_open3d`). Live points are taken only inside the (dilated) footprint
of the visible model points and within ``icp.target_dist_m`` of the predicted model, so the
table around the object and an occluder in front of it do not pull on it.

A refinement that too few points support (fitness), or that corrects the prediction by more
than a bound, is not applied (:func:`refine_pose`): the caller keeps the prediction and says
why.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from robot_io.frame import Frame
from robot_io.geometry import backproject, pca_normals
from track.config import IcpConfig, TrackConfig
from track.model import thin, visible_model_points
from track.rigid import transform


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
    k = 2 * config.icp.dilate_px + 1
    foot = cv2.dilate(foot, np.ones((k, k), np.uint8))
    depth = np.where(foot > 0, frame.depth, 0.0).astype(np.float32)
    depth[(depth < config.depth_min_m) | (depth > config.depth_max_m)] = 0.0
    p, _ = backproject(depth, frame.K, frame.T_world_cam, config.icp.stride_px)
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
        d, _ = cKDTree(pred).query(target, distance_upper_bound=config.icp.target_dist_m)
        target = target[np.isfinite(d)]
    cap = config.icp.max_points
    return thin(pred[seen], cap), thin(target, 2 * cap)


def point_to_plane_icp(
    source: np.ndarray,  # [S,3]
    target: np.ndarray,  # [M,3]
    icp: IcpConfig = IcpConfig(),
    anchors: tuple[np.ndarray, np.ndarray] | None = None,  # ([A,3] from, [A,3] to)
    *,
    prepared: tuple[object, np.ndarray] | None = None,  # target's (cKDTree, [M,3] normals)
) -> tuple[np.ndarray, float, float]:  # T [4,4] (target ≈ T source), fitness, rmse [m]
    """Robust point-to-plane ICP from the identity: nearest neighbours within
    ``icp.max_corr_m``, Tukey-weighted Gauss-Newton on the linearised point-to-plane error,
    each increment damped by ``icp.damping`` x the largest curvature.

    ``anchors`` (the tracked 3-D correspondences, moved by the same prediction as
    ``source``) join the same least squares as point-to-point terms of weight
    ``icp.track_weight``: the depth decides where the surface pins the pose down, the tracks
    where it does not (a flat face slides in its plane, a drawer front along itself). The
    damping is the last prior on the prediction, for directions neither constrains.
    ``open3d``'s ICP has neither (see :func:`point_to_plane_icp_open3d`, which agrees where
    the geometry is well posed).
    """
    from scipy.spatial.transform import Rotation

    source = np.asarray(source, np.float64)
    target = np.asarray(target, np.float64)
    tree, n = prepared if prepared is not None else prepare_target(target, icp)
    # Centred at the source, rotations scaled by its size: the curvature's eigenvalues
    # compare turns and shifts in one unit.
    c = source.mean(0)
    L = max(float(np.sqrt(((source - c) ** 2).sum(1).mean())), 1e-3)
    T = np.eye(4)
    k = icp.tukey_m
    for _ in range(icp.iterations):
        p = transform(T, source)
        d, j = tree.query(p, distance_upper_bound=icp.max_corr_m)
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
            A = A + icp.track_weight * Ja.T @ Ja
            b = b - icp.track_weight * Ja.T @ ra
        lam = icp.damping * max(float(np.linalg.eigvalsh(A)[-1]), 1e-12)
        x = np.linalg.solve(A + lam * np.eye(6), b)
        dT = np.eye(4)
        dT[:3, :3] = Rotation.from_rotvec(x[:3] / L).as_matrix()
        # About the centroid: p' = R (p - c) + c + t.
        dT[:3, 3] = c + x[3:] - dT[:3, :3] @ c
        T = dT @ T
        if np.linalg.norm(x) < 1e-5:  # < 10 µm and ~10 µrad x size
            break
    d, _ = tree.query(transform(T, source), distance_upper_bound=icp.max_corr_m)
    ok = np.isfinite(d)
    fitness = float(ok.mean()) if len(d) else 0.0
    rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else 0.0
    return T, fitness, rmse


def prepare_target(
    target: np.ndarray,  # [M,3]
    icp: IcpConfig = IcpConfig(),
) -> tuple[object, np.ndarray]:  # (cKDTree over target, [M,3] normals)
    """What :func:`point_to_plane_icp` needs of its target, for registering many sources
    to one target."""
    from scipy.spatial import cKDTree

    target = np.asarray(target, np.float64)
    return cKDTree(target), pca_normals(target, icp.normal_radius_m)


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


def point_to_plane_icp_open3d(
    source: np.ndarray,  # [S,3]
    target: np.ndarray,  # [M,3]
    icp: IcpConfig = IcpConfig(),
) -> tuple[np.ndarray, float, float]:  # T [4,4], fitness, rmse [m]
    """The same registration with ``open3d.pipelines.registration`` (Tukey point-to-plane,
    undamped): the library twin :func:`point_to_plane_icp` is tested against."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(source)))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(target)))
    dst.estimate_normals(
        o3d.geometry.KDTreeSearchParamHybrid(radius=icp.normal_radius_m, max_nn=16)
    )
    res = reg.registration_icp(
        src,
        dst,
        icp.max_corr_m,
        np.eye(4),
        reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=icp.tukey_m)),
        reg.ICPConvergenceCriteria(
            relative_fitness=1e-9, relative_rmse=1e-9, max_iteration=icp.iterations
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

    need = config.icp.min_points
    if len(source) < need or len(target) < need:
        why = f"too few points (model {len(source)}, live {len(target)} < {need})"
        return result(np.eye(4), 0.0, 0.0, why)
    anchors = None
    if tracks is not None and config.icp.track_weight > 0:
        anchors = (transform(T_pred, np.asarray(tracks[0], np.float64)), tracks[1])
    T_c, fit, rmse = point_to_plane_icp(source, target, config.icp, anchors)
    out = result(T_c, fit, rmse, "")
    if fit < config.icp.min_fitness:
        return result(T_c, fit, rmse, f"fitness {fit:.2f} < {config.icp.min_fitness:.2f}")
    if out.correction_deg > config.icp.max_correction_deg:
        why = f"correction {out.correction_deg:.1f}° > {config.icp.max_correction_deg}°"
        return result(T_c, fit, rmse, why)
    if out.correction_m > config.icp.max_correction_m:
        return result(
            T_c,
            fit,
            rmse,
            f"correction {out.correction_m * 100:.1f} cm > {config.icp.max_correction_m * 100} cm",
        )
    return out
