"""Do the top grasps close on the asked part? A check on simulated, labelled scans.

Issue 5's acceptance: on simulated scenes the top grasps close on the asked part (mug
handle, screwdriver handle) in ≥ 90 % of cases, against ground-truth part labels. The query
(object/part selection) is not needed for that: the ground-truth part *is* the selection.

A scan's labelled depth (every frame) is back-projected into one world cloud, merged per
voxel with the majority part label; ``propose_grasps`` then runs with the part mask, the
known table plane and the camera positions. A grasp *closes on the part* when most of the
scene points between its pads belong to the part and both contacts lie on the part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from grasp.config import GraspConfig
from grasp.gripper import closing_region
from grasp.sampler import propose_grasps
from grasp.types import Grasp, GraspResult
from robot_io.geometry import backproject

# Parts the check asks for by default (the handles a top-down FR3 grasp can reach).
DEFAULT_PARTS: tuple[str, ...] = ("mug/handle", "screwdriver/handle", "pan/handle", "drawer/handle")
# Pixels of these objects are not scene geometry to grasp or avoid: the arm moves during the
# scan (its points would smear along its path), and background has no depth.
_SKIP_OBJECTS = ("background", "robot")


@dataclass(frozen=True)
class LabelledCloud:
    points: np.ndarray  # [N, 3] world, voxel means
    part: np.ndarray  # [N] int index into part_names (majority label per voxel)
    part_names: tuple[str, ...]  # "mug/handle" style
    camera_positions: np.ndarray  # [C, 3] world camera centres of the frames used
    table_height_m: float  # world z of the table top (plane z = h, up +z)


@dataclass(frozen=True)
class CloseCheck:
    """How well a grasp closes on the asked part."""

    part_fraction: float  # fraction of the points between the pads that are the part
    contacts_on_part: bool  # both contacts within ``contact_radius_m`` of a part point
    ok: bool  # part_fraction >= the threshold and contacts_on_part


def labelled_cloud(
    dataset,  # robot_io.dataset.Dataset with labelled frames
    voxel_m: float = 0.003,
    stride: int = 2,
) -> LabelledCloud:
    """All labelled frames back-projected and merged per voxel (majority part label)."""
    index: dict[str, int] = {}
    pts_all, lab_all, cams = [], [], []
    for f in dataset:
        if f.labels is None:
            continue
        p, uv = backproject(f.depth, f.K, f.T_world_cam, stride=stride)
        pid = f.labels.part_ids[uv[:, 1], uv[:, 0]]
        oid = f.labels.object_ids[uv[:, 1], uv[:, 0]]
        skip = np.isin(oid, [k for k, n in enumerate(f.labels.object_names) if n in _SKIP_OBJECTS])
        # Frames may list parts differently: map each frame's ids to one global index.
        lut = np.array([index.setdefault(n, len(index)) for n in f.labels.part_names])
        keep = ~skip & (pid > 0)
        pts_all.append(p[keep])
        lab_all.append(lut[pid[keep]])
        cams.append(f.T_world_cam[:3, 3])
    if not pts_all:
        raise ValueError("the data set holds no labelled frames")
    pts = np.concatenate(pts_all)
    lab = np.concatenate(lab_all)
    key = np.floor(pts / voxel_m).astype(np.int64)
    key -= key.min(0)
    span = key.max(0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    _, inv = np.unique(flat, return_inverse=True)
    inv = inv.reshape(-1)
    nv = int(inv.max()) + 1
    cnt = np.bincount(inv, minlength=nv)[:, None]
    mean = np.stack([np.bincount(inv, pts[:, k], nv) for k in range(3)], 1) / cnt
    # Majority label per voxel: count (voxel, label) pairs, keep each voxel's largest.
    votes = np.zeros((nv, len(index)), dtype=np.int64)
    np.add.at(votes, (inv, lab), 1)
    table_h = float(dataset.meta.get("scene", {}).get("table", {}).get("height_m", 0.0))
    return LabelledCloud(
        points=mean,
        part=votes.argmax(1),
        part_names=tuple(sorted(index, key=index.get)),
        camera_positions=np.stack(cams),
        table_height_m=table_h,
    )


def closes_on_part(
    grasp: Grasp,
    points: np.ndarray,  # [N, 3] scene
    is_part: np.ndarray,  # [N] bool
    part_tree: cKDTree,  # over points[is_part]
    config: GraspConfig,
    min_fraction: float = 0.5,
    contact_radius_m: float = 0.005,
) -> CloseCheck:
    """Part fraction between the pads (fully open closing region) and contacts on the part."""
    lo, hi = closing_region(config.gripper)
    T = grasp.T_world_grasp
    local = (points - T[:3, 3]) @ T[:3, :3]
    inside = np.all((local >= lo) & (local <= hi), axis=1)
    frac = float(is_part[inside].mean()) if inside.any() else 0.0
    d, _ = part_tree.query(grasp.contacts)
    on = bool(np.all(d <= contact_radius_m))
    return CloseCheck(frac, on, frac >= min_fraction and on)


@dataclass(frozen=True)
class TruthCheck:
    """A grasp closed on the ground-truth geometry (not on the cloud it was proposed on)."""

    part_fraction: float  # fraction of the true points between the pads that are the part
    contacts_on_part: bool  # the true points each pad meets first are mostly the part
    collides: bool  # a true point lies inside a gripper box (deeper than the tolerance)
    ok: bool  # part_fraction >= the threshold, contacts on the part, no collision


def closes_on_truth(
    grasp: Grasp,
    points: np.ndarray,  # [N, 3] ground-truth scene points
    is_part: np.ndarray,  # [N] bool
    config: GraspConfig,
    min_fraction: float = 0.5,
    penetration_tol_m: float = 0.002,
) -> TruthCheck:
    """Close the pads of ``grasp`` on the true geometry: what does each pad meet first?

    Grasps proposed on a reconstruction (a Gaussian scene) carry contacts on the
    reconstructed surface, a few millimetres off the true one; this check ignores them and
    takes, on each side, the true points within ``config.contact_tolerance_m`` of the
    outermost true point between the pads, and asks that most of them be the part. The hand
    (fully open, as it approaches) must not hold a true point deeper than
    ``penetration_tol_m`` inside any of its boxes.
    """
    from grasp.gripper import gripper_boxes

    T = grasp.T_world_grasp
    local = (points - T[:3, 3]) @ T[:3, :3]
    lo, hi = closing_region(config.gripper)
    inside = np.all((local >= lo) & (local <= hi), axis=1)
    if not inside.any():
        return TruthCheck(0.0, False, False, False)
    frac = float(is_part[inside].mean())
    y, part_in = local[inside, 1], is_part[inside]
    tol = config.contact_tolerance_m
    left, right = y >= y.max() - tol, y <= y.min() + tol
    on = bool(part_in[left].mean() >= 0.5 and part_in[right].mean() >= 0.5)
    collides = False
    for c, h in gripper_boxes(config.gripper):
        h = np.maximum(h - penetration_tol_m, 0.0)
        if np.any(np.all(np.abs(local - c) <= h, axis=1)):
            collides = True
            break
    return TruthCheck(frac, on, collides, frac >= min_fraction and on and not collides)


def check_part(
    cloud: LabelledCloud,
    part_name: str,
    config: GraspConfig = GraspConfig(),
    top: int = 5,
) -> dict:
    """Grasps on one GT part: top-1 / top-``top`` close-on-part outcome and the result."""
    if part_name not in cloud.part_names:
        return {"part": part_name, "present": False}
    is_part = cloud.part == cloud.part_names.index(part_name)
    if not is_part.any():
        return {"part": part_name, "present": False}
    result: GraspResult = propose_grasps(
        cloud.points,
        is_part,
        camera_positions=cloud.camera_positions,
        table_plane=np.array([0.0, 0.0, 1.0, -cloud.table_height_m]),
        config=config,
    )
    tree = cKDTree(cloud.points[is_part])
    checks = [closes_on_part(g, cloud.points, is_part, tree, config) for g in result.grasps[:top]]
    return {
        "part": part_name,
        "present": True,
        "part_points": int(is_part.sum()),
        "grasps": len(result.grasps),
        "reason": result.reason,
        "top1_ok": bool(checks and checks[0].ok),
        "topk_ok": [c.ok for c in checks],
        "top1_part_fraction": round(checks[0].part_fraction, 3) if checks else None,
        "top1_contacts_on_part": bool(checks and checks[0].contacts_on_part),
        "seconds": round(result.timings.get("total", 0.0), 4),
    }


def check_scene_part(
    scene,  # splat.GaussianScene with ground-truth labels per Gaussian in its metadata
    cloud: LabelledCloud,  # the labelled scan the scene was built from (true geometry)
    part_name: str,
    camera_positions: np.ndarray,  # [C, 3]
    config: GraspConfig | None = None,
    top: int = 5,
    repeats: int = 1,
) -> dict:
    """``propose_on_scene`` on the Gaussians labelled ``part_name``; the top grasps are
    checked against the scan's true geometry and labels (``closes_on_truth``)."""
    import statistics
    import time

    from grasp.config import SCENE_GRASP_CONFIG
    from grasp.scene_grasps import propose_on_scene
    from splat.ground_truth import scene_ground_truth

    config = SCENE_GRASP_CONFIG if config is None else config
    gt = scene_ground_truth(scene)
    if gt is None:
        raise ValueError("scene: no ground-truth labels per Gaussian in its metadata")
    mask = gt.part_mask(part_name)
    if mask is None or not mask.any() or part_name not in cloud.part_names:
        return {"part": part_name, "present": False}
    obj = gt.object_mask(part_name.split("/")[0])
    plane = np.array([0.0, 0.0, 1.0, -cloud.table_height_m])
    walls, cpus, result = [], [], None
    for _ in range(max(1, repeats)):
        t, c = time.perf_counter(), time.process_time()
        result = propose_on_scene(
            scene,
            np.flatnonzero(mask),
            object_indices=None if obj is None else np.flatnonzero(obj),
            camera_positions=camera_positions,
            table_plane=plane,
            config=config,
        )
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    is_part = cloud.part == cloud.part_names.index(part_name)
    checks = [closes_on_truth(g, cloud.points, is_part, config) for g in result.grasps[:top]]
    return {
        "part": part_name,
        "present": True,
        "part_gaussians": int(mask.sum()),
        "surface_part_points": int(result.counts.get("surface_part_points", 0)),
        "grasps": len(result.grasps),
        "reason": result.reason,
        "counts": result.counts,
        "top1_ok": bool(checks and checks[0].ok),
        "topk_ok": [c.ok for c in checks],
        "top1_part_fraction": round(checks[0].part_fraction, 3) if checks else None,
        "top1_contacts_on_part": bool(checks and checks[0].contacts_on_part),
        "top1_collides": bool(checks and checks[0].collides),
        "median_s": round(statistics.median(walls), 4),
        "median_cpu_s": round(statistics.median(cpus), 4),
        "stages_s": {k: round(v, 4) for k, v in result.timings.items()},
        "top1": result.grasps[0].to_dict() if result.grasps else None,
    }
