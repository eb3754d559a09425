"""Rigid motion from 3-D correspondences: weighted Kabsch inside RANSAC.

``p_dst ≈ R p_src + t``: both in the world frame, ``p_src`` where the points were (on the
object at its reference pose), ``p_dst`` where they are now. Several cameras stack their
correspondences (already in the world frame) into one solve.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class RigidUpdate:
    """A solved rigid motion and how well the correspondences agree with it."""

    T: np.ndarray  # [4,4] world -> world (p_dst = T p_src)
    inliers: np.ndarray  # [M] bool
    residual_m: float  # weighted RMS distance of the inliers after the motion [m]

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())

    @property
    def rotation_deg(self) -> float:
        return float(np.degrees(Rotation.from_matrix(self.T[:3, :3]).magnitude()))


def kabsch(
    p_src: np.ndarray,  # [M,3]
    p_dst: np.ndarray,  # [M,3]
    weights: np.ndarray | None = None,  # [M] >= 0
) -> np.ndarray:  # [4,4]
    """Weighted least-squares rigid ``T`` with ``p_dst ≈ T p_src`` (M >= 3, not collinear)."""
    p_src = np.asarray(p_src, np.float64)
    p_dst = np.asarray(p_dst, np.float64)
    w = np.ones(len(p_src)) if weights is None else np.asarray(weights, np.float64)
    if len(p_src) < 3 or p_src.shape != p_dst.shape or w.sum() <= 0:
        raise ValueError(
            f"kabsch: need >= 3 matched points with positive weight, got {p_src.shape} "
            f"and {p_dst.shape}"
        )
    ws = w / w.sum()
    c_src, c_dst = ws @ p_src, ws @ p_dst
    # align_vectors(a, b) minimises sum w |a - R b|^2, i.e. rotates b (source) onto a.
    R, _ = Rotation.align_vectors(p_dst - c_dst, p_src - c_src, weights=w)
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = c_dst - T[:3, :3] @ c_src
    return T


def residuals(T: np.ndarray, p_src: np.ndarray, p_dst: np.ndarray) -> np.ndarray:  # [M] [m]
    """Distance of each ``T p_src`` from its ``p_dst``."""
    return np.linalg.norm(p_src @ T[:3, :3].T + T[:3, 3] - p_dst, axis=1)


def ransac_rigid(
    p_src: np.ndarray,  # [M,3]
    p_dst: np.ndarray,  # [M,3]
    weights: np.ndarray | None = None,  # [M]
    *,
    iterations: int = 64,
    threshold_m: float = 0.006,
    rng: np.random.Generator | None = None,
) -> RigidUpdate | None:
    """The rigid motion most (weighted) correspondences agree with, refitted on its
    inliers; None when fewer than 3 points are given or every sample is degenerate."""
    p_src = np.asarray(p_src, np.float64)
    p_dst = np.asarray(p_dst, np.float64)
    m = len(p_src)
    if m < 3:
        return None
    w = np.ones(m) if weights is None else np.asarray(weights, np.float64)
    rng = rng or np.random.default_rng(0)
    # All minimal-sample hypotheses at once (batched SVD Kabsch): a Python loop over
    # hypotheses would cost more than everything else in a tracking step.
    idx = np.argpartition(rng.random((iterations, m)), 2, axis=1)[:, :3]  # [I,3] distinct
    A, B = p_src[idx], p_dst[idx]  # [I,3,3]
    # Nearly collinear triples fix no rotation about their line: skip them.
    area = np.linalg.norm(np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]), axis=1)
    cA, cB = A.mean(1), B.mean(1)
    H = np.einsum("ikx,iky->ixy", A - cA[:, None], B - cB[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("iyx,izy->ixz", Vt, U)))
    D = np.tile(np.eye(3), (iterations, 1, 1))
    D[:, 2, 2] = d
    R = np.einsum("iyx,iyz,iwz->ixw", Vt, D, U)  # V D Uᵀ
    t = cB - np.einsum("ixy,iy->ix", R, cA)
    r = np.linalg.norm(np.einsum("ixy,my->imx", R, p_src) + t[:, None] - p_dst[None], axis=2)
    score = ((r < threshold_m) * w[None]).sum(1)
    score[area < 1e-6] = -1.0
    best = int(np.argmax(score))
    if score[best] < 0:
        return None
    best_T = np.eye(4)
    best_T[:3, :3], best_T[:3, 3] = R[best], t[best]
    T = best_T
    inl = residuals(T, p_src, p_dst) < threshold_m
    for _ in range(2):  # refit on the inliers; the consensus set can grow once refitted
        if inl.sum() < 3:
            break
        T = kabsch(p_src[inl], p_dst[inl], w[inl])
        inl = residuals(T, p_src, p_dst) < threshold_m
    r = residuals(T, p_src, p_dst)
    res = float(np.sqrt(np.average(r[inl] ** 2, weights=w[inl]))) if inl.any() else np.inf
    return RigidUpdate(T=T, inliers=inl, residual_m=res)


def stack_correspondences(
    per_camera: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray | None]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate ``(p_src [M_i,3], p_dst [M_i,3], weights [M_i] | None)`` of several
    cameras into one problem: ``(p_src [M,3], p_dst [M,3], weights [M], camera [M] int)``.

    All points must already be in the world frame; each point is one measurement, so a
    camera that sees more of the object counts for more.
    """
    src, dst, w, cam = [], [], [], []
    for k, (a, b, wk) in enumerate(per_camera):
        a = np.asarray(a, np.float64).reshape(-1, 3)
        b = np.asarray(b, np.float64).reshape(-1, 3)
        if a.shape != b.shape:
            raise ValueError(f"stack_correspondences: camera {k} has {a.shape} vs {b.shape}")
        src.append(a)
        dst.append(b)
        w.append(np.ones(len(a)) if wk is None else np.asarray(wk, np.float64).reshape(-1))
        cam.append(np.full(len(a), k, np.int64))
    if not src:
        z = np.zeros((0, 3))
        return z, z.copy(), np.zeros(0), np.zeros(0, np.int64)
    return np.concatenate(src), np.concatenate(dst), np.concatenate(w), np.concatenate(cam)


def pose_error(
    T_est: np.ndarray,  # [4,4]
    T_true: np.ndarray,  # [4,4]
) -> tuple[float, float]:  # (translation [m], rotation [deg])
    """Distance between the origins and the angle of ``R_est R_trueᵀ``."""
    dt = float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    dR = T_est[:3, :3] @ T_true[:3, :3].T
    ang = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))))
    return dt, ang


def extrapolate_motion(
    T_prev: np.ndarray,  # [4,4] an earlier total motion (world -> world)
    T_last: np.ndarray,  # [4,4] the latest total motion
    centre: np.ndarray,  # [3] the object's centre at T_last (world) [m]
    fraction: float,  # how many of the last intervals to go on for
) -> np.ndarray:  # [4,4] predicted total motion
    """Constant velocity: over ``fraction`` more of the interval from ``T_prev`` to
    ``T_last``, the object's centre moves on as it moved in it and the object turns about
    that centre as it turned in it (a turn about the world origin would, scaled, also
    shift the object)."""
    step = np.asarray(T_last, np.float64) @ np.linalg.inv(np.asarray(T_prev, np.float64))
    c = np.asarray(centre, np.float64)
    c_prev = np.linalg.solve(step[:3, :3], c - step[:3, 3])  # where the centre was
    shift = c - c_prev
    R = Rotation.from_rotvec(fraction * Rotation.from_matrix(step[:3, :3]).as_rotvec())
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = c + fraction * shift - T[:3, :3] @ c
    return T @ T_last


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:  # [4,4], [N,3] -> [N,3]
    """Points ``p`` moved by the rigid motion ``T``."""
    return p @ T[:3, :3].T + T[:3, 3]
