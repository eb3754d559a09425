"""Plain point clouds for the grasp CLI and benchmark: reading, cropping, the table plane."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def read_cloud(path: str | Path) -> np.ndarray:  # [N, 3] float64
    """Points of a ``.pcd`` or ``.ply`` file (open3d; a small ASCII reader without it)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no point cloud at {path}")
    if path.suffix.lower() not in (".pcd", ".ply"):
        raise ValueError(f"{path}: expected a .pcd or .ply point cloud")
    try:
        import open3d as o3d
    except ImportError:  # open3d needs system libraries (libusb) some machines lack
        return _read_ascii(path)
    pts = np.asarray(o3d.io.read_point_cloud(str(path)).points, dtype=np.float64)
    if len(pts) == 0:
        pts = _read_ascii(path)  # open3d reads some valid files as empty; try plainly
    return pts[np.all(np.isfinite(pts), axis=1)]


def _read_ascii(path: Path) -> np.ndarray:
    lines = path.read_text(errors="replace").splitlines()
    if path.suffix.lower() == ".pcd":
        fields = next(ln.split()[1:] for ln in lines if ln.startswith("FIELDS"))
        start = next(i for i, ln in enumerate(lines) if ln.startswith("DATA")) + 1
        if "ascii" not in lines[start - 1]:
            raise ValueError(f"{path}: only ASCII PCD is readable without open3d")
    else:
        if not lines or lines[0].strip() != "ply" or "ascii" not in lines[1]:
            raise ValueError(f"{path}: only ASCII PLY is readable without open3d")
        fields, start, in_vertex = [], 0, False
        for i, ln in enumerate(lines):
            tok = ln.split()
            if tok[:2] == ["element", "vertex"]:
                in_vertex = True
            elif tok[:1] == ["element"]:
                in_vertex = False
            elif tok[:1] == ["property"] and in_vertex:
                fields.append(tok[-1])
            elif tok[:1] == ["end_header"]:
                start = i + 1
                break
    cols = [fields.index(c) for c in ("x", "y", "z")]
    data = np.array([ln.split() for ln in lines[start:] if ln.strip()], dtype=np.float64)
    pts = data[:, cols] if len(data) else np.zeros((0, 3))
    return pts[np.all(np.isfinite(pts), axis=1)]


def write_ply(path: str | Path, points: np.ndarray) -> Path:  # points [N, 3]
    """An ASCII PLY of the points (readable by open3d and the reader above)."""
    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    head = f"ply\nformat ascii 1.0\nelement vertex {len(pts)}\n"
    head += "property float x\nproperty float y\nproperty float z\nend_header\n"
    body = "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in pts)
    path.write_text(head + body + ("\n" if len(pts) else ""))
    return path


def segment_plane(
    points: np.ndarray,  # [N, 3]
    distance_m: float = 0.005,
    iterations: int = 500,
    seed: int = 0,
    towards: np.ndarray | None = None,  # [3] the normal is flipped to face this point
) -> tuple[np.ndarray, np.ndarray]:  # plane [4] (unit n, d), inlier mask [N]
    """The dominant plane by RANSAC (open3d ``segment_plane``; numpy without it)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        raise ValueError(f"points: need at least 3 to fit a plane, got {len(pts)}")
    try:
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.utility.random.seed(seed)
        plane, _ = pcd.segment_plane(distance_m, 3, iterations)
        plane = np.asarray(plane, dtype=np.float64)
    except ImportError:
        rng = np.random.default_rng(seed)
        best, plane = -1, np.array([0.0, 0.0, 1.0, 0.0])
        for _ in range(iterations):
            a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
            n = np.cross(b - a, c - a)
            if np.linalg.norm(n) < 1e-12:
                continue
            n /= np.linalg.norm(n)
            cnt = int((np.abs(pts @ n - n @ a) < distance_m).sum())
            if cnt > best:
                best, plane = cnt, np.r_[n, -n @ a]
    plane = plane / np.linalg.norm(plane[:3])
    if towards is not None and plane[:3] @ towards + plane[3] < 0:
        plane = -plane
    inliers = np.abs(pts @ plane[:3] + plane[3]) < distance_m
    return plane, inliers


def crop_mask(
    points: np.ndarray,  # [N, 3]
    box_min: np.ndarray,  # [3]
    box_max: np.ndarray,  # [3]
) -> np.ndarray:  # [N] bool
    """Points inside the axis-aligned box."""
    return np.all((points >= box_min) & (points <= box_max), axis=1)
