"""Pictures of grasps: gripper box wireframes over the point cloud, to a PNG (matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from grasp.gripper import FRANKA_HAND, GripperConfig, box_corners, gripper_boxes
from grasp.types import Grasp

# Corner index pairs of a box's 12 edges (corners as in ``box_corners``: bit i = axis i).
_EDGES = [(a, b) for a in range(8) for b in range(8) if a < b and bin(a ^ b).count("1") == 1]


def gripper_segments(
    T_world_grasp: np.ndarray,  # [4, 4]
    config: GripperConfig = FRANKA_HAND,
    opening_m: float | None = None,
) -> np.ndarray:  # [L, 2, 3] world line segments of every box edge
    """Wireframe of the gripper boxes at a grasp pose."""
    segs = []
    for c, h in gripper_boxes(config, opening_m):
        pw = box_corners(c, h) @ T_world_grasp[:3, :3].T + T_world_grasp[:3, 3]
        segs.extend((pw[a], pw[b]) for a, b in _EDGES)
    return np.asarray(segs)


def _rotation_to_z(up: np.ndarray) -> np.ndarray:  # [3, 3] taking ``up`` onto +z
    up = up / np.linalg.norm(up)
    v = np.cross(up, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(v), up[2]
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + K + K @ K * ((1 - c) / s**2)


def render_grasps(
    path: str | Path,
    points: np.ndarray,  # [N, 3] scene
    grasps: Sequence[Grasp],
    *,
    part_mask: np.ndarray | None = None,  # [N] bool, drawn in orange
    config: GripperConfig = FRANKA_HAND,
    top: int = 5,
    up: Sequence[float] = (0.0, 0.0, 1.0),
    title: str | None = None,
    max_points: int = 20000,
    focus_m: float | None = 0.25,
) -> Path:
    """Write a PNG of the cloud (grey, part orange) with the best ``top`` grippers drawn
    (best green, the others blue); ``up`` is drawn upwards."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pts = np.asarray(points, dtype=np.float64)
    part = np.zeros(len(pts), dtype=bool) if part_mask is None else np.asarray(part_mask, bool)
    R = _rotation_to_z(np.asarray(up, dtype=np.float64))
    centre = pts[part].mean(0) if part.any() else (pts.mean(0) if len(pts) else np.zeros(3))
    if focus_m is not None and len(pts):
        near = np.linalg.norm(pts - centre, axis=1) < focus_m
        pts, part = pts[near], part[near]
    rng = np.random.default_rng(0)
    if len(pts) > max_points:
        keep = rng.choice(len(pts), max_points, replace=False)
        pts, part = pts[keep], part[keep]
    q = (pts - centre) @ R.T
    fig = plt.figure(figsize=(7, 6), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    ax.scatter(*q[~part].T, s=0.6, c="0.55", alpha=0.5, linewidths=0)
    ax.scatter(*q[part].T, s=1.5, c="tab:orange", alpha=0.9, linewidths=0)
    for k, g in enumerate(list(grasps)[:top][::-1]):
        best = k == min(top, len(grasps)) - 1
        segs = (gripper_segments(g.T_world_grasp, config) - centre) @ R.T
        ax.add_collection3d(
            Line3DCollection(
                segs, colors="tab:green" if best else "tab:blue", linewidths=1.6 if best else 0.8
            )
        )
        c = (g.contacts - centre) @ R.T
        ax.scatter(*c.T, s=12, c="red")
    lim = max(float(np.abs(q).max()) if len(q) else 0.1, 0.05)
    lim = min(lim, focus_m or lim)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=25, azim=-60)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("up [m]")
    ax.set_title(title or f"{len(grasps)} grasps (best {min(top, len(grasps))} drawn)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
