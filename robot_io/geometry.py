"""Small pure functions over poses, pinhole cameras and point clouds (numpy).

The project's one geometry toolkit: every layer above (splat, grasp, track, app) takes its
unit vectors, rigid transforms, projections, plane fits, PCA normals and voxel grids from
here, so each idea has one implementation and one set of tests.
"""

from __future__ import annotations

import numpy as np


def backproject(
    depth: np.ndarray,  # [H, W] [m], 0 = invalid
    K: np.ndarray,  # [3, 3]
    T_world_cam: np.ndarray | None = None,  # [4, 4]
    stride: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Lift valid depth pixels to 3-D.

    Returns ``(p, uv)``: points ``[M, 3]`` (world frame when ``T_world_cam`` is given, else
    camera frame) and their integer pixel coordinates ``[M, 2]`` (u = column, v = row).
    """
    h, w = depth.shape
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    z = depth[v, u]
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    p = np.stack([x, y, z], axis=1)
    if T_world_cam is not None:
        p = p @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    return p, np.stack([u, v], axis=1)


# Plans store poses rounded to 1e-6 (robot_io.plans), so a rotation read back from a plan is
# orthonormal only to ~1e-6: what a plan's pose is checked against.
PLAN_POSE_ATOL = 1e-5


def nearest_rotation(M: np.ndarray) -> np.ndarray:  # [3, 3] -> [3, 3]
    """The rotation nearest ``M`` (its SVD projection onto SO(3), never a reflection)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    return U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt


def nearest_rigid(T: np.ndarray) -> np.ndarray:  # [4, 4] -> [4, 4]
    """``T`` with its rotation replaced by the nearest rotation, the last row exact."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = nearest_rotation(T[:3, :3]), T[:3, 3]
    return out


def is_rigid(T: np.ndarray, atol: float = 1e-4) -> bool:
    """True when ``T`` is a finite 4x4 homogeneous rigid transform."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
        and np.allclose(T[3], [0, 0, 0, 1], atol=atol)
    )


def look_at(
    eye: np.ndarray,  # [3]
    target: np.ndarray,  # [3]
    up: np.ndarray = np.array([0.0, 0.0, 1.0]),  # [3]
) -> np.ndarray:
    """``T_world_cam`` [4, 4] of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along up: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] from unit quaternions [..., 4] (w, x, y, z)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def reproject_depth(
    depth: np.ndarray,  # [H, W] [m] in the source (depth) camera, 0 = invalid
    K_src: np.ndarray,  # [3, 3]
    K_dst: np.ndarray,  # [3, 3]
    T_src_dst: np.ndarray,  # [4, 4] pose of the destination camera in the source camera frame
    shape_dst: tuple[int, int] | None = None,  # (H, W) of the destination image
) -> np.ndarray:
    """Depth as the destination camera would see it [H', W'] (float32, 0 = no sample).

    Used to register a depth camera to a separate colour camera. Each source pixel lands on
    its nearest destination pixel; where several land, the nearest surface wins.
    """
    h, w = shape_dst or depth.shape
    p_src, _ = backproject(depth, K_src)
    T_dst_src = np.linalg.inv(np.asarray(T_src_dst, dtype=np.float64))
    p = p_src @ T_dst_src[:3, :3].T + T_dst_src[:3, 3]
    z = p[:, 2]
    front = z > 1e-6
    p, z = p[front], z[front]
    u = np.rint(K_dst[0, 0] * p[:, 0] / z + K_dst[0, 2]).astype(np.int64)
    v = np.rint(K_dst[1, 1] * p[:, 1] / z + K_dst[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.full(h * w, np.inf)
    np.minimum.at(out, v[inside] * w + u[inside], z[inside])
    out[~np.isfinite(out)] = 0.0
    return out.reshape(h, w).astype(np.float32)


def project_points(
    p_world: np.ndarray,  # [N, 3]
    K: np.ndarray,  # [3, 3]
    T_world_cam: np.ndarray,  # [4, 4]
    width: int,
    height: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest pixels of world points: ``(u [N], v [N], z [N], inside [N])``.

    ``u``/``v`` are integer column/row (valid only where ``inside``: in front of the camera
    and within the image); ``z`` is the depth along the camera axis [m].
    """
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    pc = (np.asarray(p_world, dtype=np.float64) - t) @ R
    z = pc[:, 2]
    inside = z > 1e-3
    zs = np.where(inside, z, 1.0)
    u = np.floor(pc[:, 0] / zs * K[0, 0] + K[0, 2] + 0.5).astype(np.int64)
    v = np.floor(pc[:, 1] / zs * K[1, 1] + K[1, 2] + 0.5).astype(np.int64)
    inside &= (u >= 0) & (u < width) & (v >= 0) & (v < height)
    return u, v, z, inside


def unit(v: np.ndarray) -> np.ndarray:  # [..., K] -> [..., K]
    """``v`` scaled to unit length along its last axis (a zero vector stays zero)."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


# ---------------------------------------------------------------------------- point clouds
def fit_plane_ransac(
    points: np.ndarray,  # [M, 3]
    distance_m: float,
    iterations: int,
    rng: np.random.Generator,
    *,
    draw: str = "distinct",
    refine: bool = True,
    fallback: tuple[float, float, float] = (0.0, 0.0, 1.0),
    up: np.ndarray | tuple[float, float, float] | None = None,  # [3]
) -> tuple[np.ndarray, float]:  # unit n [3], d: the plane n·p + d = 0
    """The plane through the most points (within ``distance_m``) by RANSAC over point triples.

    ``draw`` says how ``rng`` picks the triples, so that each caller keeps its random stream:
    ``"distinct"`` draws three distinct points per iteration (``rng.choice``), ``"batch"``
    draws all ``iterations`` triples up front (``rng.integers``; a triple with a repeat is
    degenerate and skipped). ``refine`` replaces the best plane by the least-squares plane of
    its inliers (when there are at least 3). ``fallback`` is the normal (with d = 0) when no
    triple spans a plane; with ``up`` the normal is flipped to point to its side. numpy, not
    open3d's ``segment_plane``, whose random stream is not seedable across versions.
    """
    m = len(points)
    best_n, best_d, best_count = np.asarray(fallback, dtype=np.float64), 0.0, -1

    def triples():
        if draw == "batch":
            yield from points[rng.integers(0, m, (iterations, 3))]
        elif draw == "distinct":
            for _ in range(iterations):
                yield points[rng.choice(m, 3, replace=False)]
        else:
            raise ValueError(f"fit_plane_ransac: draw must be 'distinct' or 'batch', got {draw!r}")

    for a, b, c in triples():
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n = n / norm
        d = -float(n @ a)
        count = int((np.abs(points @ n + d) < distance_m).sum())
        if count > best_count:
            best_n, best_d, best_count = n, d, count
    if refine:
        inliers = points[np.abs(points @ best_n + best_d) < distance_m]
        if len(inliers) >= 3:
            centre = inliers.mean(0)
            # full_matrices=False: the same Vt, without an [M, M] U.
            best_n = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]
            best_d = -float(best_n @ centre)
    if up is not None and best_n @ np.asarray(up, dtype=np.float64) < 0:
        best_n, best_d = -best_n, -best_d
    return best_n, best_d


def level_pose(
    points_cam: np.ndarray,  # [M, 3] one view's points in its camera frame
    distance_m: float = 0.01,
    iterations: int = 500,
    seed: int = 0,
) -> np.ndarray:  # T_world_cam [4, 4]
    """A world frame (+z up, z = 0 on the support) for a view that has no pose: +z is the
    normal of the dominant plane (:func:`fit_plane_ransac`) on the camera's side, the origin
    is where the optical axis meets that plane (the foot of the camera's perpendicular when
    the axis runs nearly along it), and +x is the image's right laid onto the plane."""
    pts = np.asarray(points_cam, dtype=np.float64)
    if len(pts) < 3:
        raise ValueError(f"level_pose: need at least 3 points to fit a plane, got {len(pts)}")
    rng = np.random.default_rng(seed)
    n, d = fit_plane_ransac(pts, distance_m, iterations, rng, draw="batch", fallback=(0, -1, 0))
    if d < 0:  # the camera (the origin) must be on the +z side: its height n·0 + d > 0
        n, d = -n, -d
    along = float(n[2])  # n · optical axis
    origin = -d * n if abs(along) < 0.1 else np.array([0.0, 0.0, -d / along])
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:  # the image's x is the normal: lay its y onto the plane
        x = np.array([0.0, 1.0, 0.0]) - n[1] * n
    x = unit(x)
    R_cam_world = np.stack([x, np.cross(n, x), n], axis=1)  # world axes in camera coordinates
    T = np.eye(4)
    T[:3, :3] = R_cam_world.T
    T[:3, 3] = -R_cam_world.T @ origin
    return T


def over_footprint(
    points: np.ndarray,  # [M, 3]
    support: np.ndarray,  # [K, 3] points on a plane (a table's inliers)
    normal: np.ndarray,  # [3] the plane's unit normal
) -> np.ndarray:  # [M] bool
    """Points whose projection along ``normal`` falls inside the convex hull of the
    ``support`` points' projection: what stands over the visible extent of a table (all
    False when the support spans no area)."""
    from scipy.spatial import ConvexHull, Delaunay, QhullError  # lazy, as in pca_normals

    n = unit(np.asarray(normal, dtype=np.float64))
    a = unit(np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0]))
    b = np.cross(n, a)
    flat = np.stack([a, b], axis=1)  # [3, 2] the plane's in-plane axes
    try:
        xy = np.asarray(support, dtype=np.float64) @ flat  # [K, 2]
        # Triangulating the hull's corners only: a few dozen points instead of K.
        hull = Delaunay(xy[ConvexHull(xy).vertices])
    except (QhullError, ValueError):  # fewer than 3 points, or all on a line
        return np.zeros(len(points), dtype=bool)
    return hull.find_simplex(np.asarray(points, dtype=np.float64) @ flat) >= 0


def pca_normals(
    points: np.ndarray,  # [M, 3]
    radius_m: float,
    max_nn: int = 16,
) -> np.ndarray:  # [M, 3] unit, unoriented
    """Each point's normal: the smallest principal axis of its neighbourhood (at most
    ``max_nn`` neighbours within ``radius_m``, the point itself always among them, as
    open3d's hybrid search)."""
    from scipy.spatial import cKDTree  # lazy: the rest of this module needs numpy only

    m = len(points)
    k = min(max_nn, m)
    dist, idx = cKDTree(points).query(points, k=k)
    idx = idx.reshape(m, k)  # k = 1 gives flat arrays
    near = dist.reshape(m, k) <= radius_m
    near[:, 0] = True  # the point itself
    nb = points[idx]  # [M, k, 3]
    mean = (nb * near[..., None]).sum(1) / near.sum(1)[:, None]
    d = (nb - mean[:, None]) * near[..., None]
    _, vec = np.linalg.eigh(np.einsum("mki,mkj->mij", d, d))
    return vec[:, :, 0]


def median_spacing(points: np.ndarray) -> float:  # points [N,3]
    """Median distance from a point to its nearest neighbour (0 for fewer than 2 points)."""
    if len(points) < 2:
        return 0.0
    from scipy.spatial import cKDTree  # lazy, as in pca_normals

    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


def voxel_groups(
    points: np.ndarray,  # [N, 3]
    voxel_m: float,  # > 0
) -> tuple[np.ndarray, np.ndarray]:  # group of each point [N], points per group [G]
    """Which occupied voxel of edge ``voxel_m`` each point falls in (groups numbered in
    voxel order), and how many points each holds: the grid :func:`voxel_means` averages on."""
    key = np.floor(points / voxel_m).astype(np.int64)
    key -= key.min(0)
    span = key.max(0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    _, group, counts = np.unique(flat, return_inverse=True, return_counts=True)
    return group.reshape(-1), counts


def voxel_means(
    values: np.ndarray,  # [N, C]
    group: np.ndarray,  # [N] from voxel_groups
    counts: np.ndarray,  # [G]
) -> np.ndarray:  # [G, C] float64
    """The mean of ``values`` over each voxel group."""
    sums = [np.bincount(group, values[:, k], len(counts)) for k in range(values.shape[1])]
    return np.stack(sums, 1) / counts[:, None]
