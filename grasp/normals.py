"""Surface normals for grasping: from the Gaussians' own shape, or estimated from centres."""

from __future__ import annotations

import numpy as np

from robot_io.geometry import pca_normals, quat_wxyz_to_matrix, unit


def normals_from_gaussians(
    quats: np.ndarray,  # [N, 4] wxyz
    log_scales: np.ndarray,  # [N, 3]
) -> np.ndarray:  # [N, 3] unit, unoriented
    """Each Gaussian's shortest axis: a flat splat lies on the surface, so that is its normal."""
    quats = np.asarray(quats, dtype=np.float64)
    log_scales = np.asarray(log_scales, dtype=np.float64)
    if quats.ndim != 2 or quats.shape[1] != 4:
        raise ValueError(f"quats must be [N, 4] (wxyz), got {quats.shape}")
    if log_scales.shape != (quats.shape[0], 3):
        raise ValueError(f"log_scales must be [{quats.shape[0]}, 3], got {log_scales.shape}")
    if quats.shape[0] == 0:
        return np.zeros((0, 3))
    R = quat_wxyz_to_matrix(quats)  # [N, 3, 3], columns = the Gaussian's axes
    k = np.argmin(log_scales, axis=1)
    return R[np.arange(len(k)), :, k]


def normals_from_centres(
    points: np.ndarray,  # [N, 3]
    radius_m: float = 0.01,
    max_nn: int = 30,
    backend: str = "auto",
) -> np.ndarray:  # [N, 3] unit, unoriented
    """Normals by local PCA of the centres (open3d ``estimate_normals``; numpy without it)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be [N, 3], got {points.shape}")
    if len(points) == 0:
        return np.zeros((0, 3))
    if backend in ("auto", "open3d"):
        try:
            import open3d as o3d
        except ImportError:  # open3d needs system libraries some machines lack
            if backend == "open3d":
                raise
        else:
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius_m, max_nn))
            n = np.asarray(pcd.normals).copy()
            if len(n) == len(points):
                return n
    return pca_normals(points, radius_m, max_nn)


def orient_normals(
    points: np.ndarray,  # [N, 3]
    normals: np.ndarray,  # [N, 3]
    camera_positions: np.ndarray | None = None,  # [C, 3]
    up: np.ndarray | None = None,  # [3] fallback tie-breaker
) -> np.ndarray:  # [N, 3] unit, facing outwards
    """Flip normals to face the cameras that saw the points (towards the mean viewing
    direction over ``camera_positions``); without cameras, away from the centroid, and
    towards ``up`` where a normal is nearly tangent to that direction."""
    points = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != points.shape:
        raise ValueError(f"normals {n.shape} must match points {points.shape}")
    if len(n) == 0:
        return n.copy()
    n = unit(n)
    if camera_positions is not None:
        cams = np.asarray(camera_positions, dtype=np.float64).reshape(-1, 3)
        if len(cams) == 0:
            raise ValueError("camera_positions must hold at least one camera")
        view = cams[None, :, :] - points[:, None, :]  # [N, C, 3]
        view = unit(view)
        ref = view.sum(1)
    else:
        ref = points - points.mean(0)
        ref = unit(ref)
        if up is not None:
            ref = ref + 0.5 * np.asarray(up, dtype=np.float64)
    flip = np.einsum("ij,ij->i", n, ref) < 0
    n[flip] *= -1.0
    return n


def compute_normals(
    points: np.ndarray,  # [N, 3]
    quats: np.ndarray | None = None,  # [N, 4]
    log_scales: np.ndarray | None = None,  # [N, 3]
    camera_positions: np.ndarray | None = None,  # [C, 3]
    method: str = "auto",
    radius_m: float = 0.01,
    up: np.ndarray | None = None,  # [3]
) -> np.ndarray:  # [N, 3]
    """Oriented normals: ``method`` "gaussians" (needs quats + log_scales), "centres", or
    "auto" (Gaussians when their shape is given, else centres)."""
    if method == "auto":
        method = "gaussians" if quats is not None and log_scales is not None else "centres"
    if method == "gaussians":
        if quats is None or log_scales is None:
            raise ValueError("method='gaussians' needs quats and log_scales")
        n = normals_from_gaussians(quats, log_scales)
        if len(n) != len(points):
            raise ValueError(f"quats hold {len(n)} Gaussians but points hold {len(points)}")
    elif method == "centres":
        n = normals_from_centres(points, radius_m)
    else:
        raise ValueError(f"method must be 'auto', 'gaussians' or 'centres', got {method!r}")
    return orient_normals(points, n, camera_positions, up)
