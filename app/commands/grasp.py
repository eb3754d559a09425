"""``graspsplats grasp CLOUD|SCENE``: antipodal grasp proposals, as JSON or a table.

On a Gaussian scene (a ``graspsplats build`` folder) ``--object``/``--part`` pick the part
by text (or ``--gt-part mug/handle`` by the ground-truth labels of a simulated build) and
``grasp.scene_grasps.propose_on_scene`` renders the part's surface from the scene (views
from the build's cameras when its data set is found) and samples grasps on it, with every
other Gaussian kept for collision.

The crop box (``--crop``) is the part to grasp; the whole cloud is used for collision.
Without ``--crop`` the whole cloud (less the table plane with ``--remove-plane``) is the part.
The dominant plane, when it holds a quarter of the cloud, is taken as the table: its normal
(facing the camera) is "up" for the approach preference, and no gripper box may go below it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

# Light modules only (numpy): the sampler (numba, scipy) is imported by run(), so that
# `graspsplats --help` does not pay for it.
from app.dataset_args import finite_float, nonnegative_int, positive_int
from grasp.cloud import crop_mask, read_cloud, segment_plane
from grasp.config import GraspConfig
from grasp.gripper import PRESETS
from splat.scene_folder import is_saved_scene


def _floats(n: int):
    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(v) for v in text.split(","))
        except ValueError:
            vals = ()
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        if not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"numbers must be finite, got {text!r}")
        return vals

    parse.__name__ = f"{n}_numbers"
    return parse


def _box(text: str) -> tuple[float, ...]:
    """--crop: XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX with each min <= its max."""
    c = _floats(6)(text)
    bad = [ax for ax, lo, hi in zip("xyz", c[:3], c[3:], strict=True) if lo > hi]
    if bad:
        raise argparse.ArgumentTypeError(
            f"{'/'.join(bad)} min is above its max in {text!r}; give XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX"
        )
    return c


def _direction(text: str) -> tuple[float, ...]:
    """--up: X,Y,Z, not all zero."""
    v = _floats(3)(text)
    if math.hypot(*v) < 1e-9:
        raise argparse.ArgumentTypeError(f"a direction cannot be zero, got {text!r}")
    return v


def _approach_deg(text: str) -> float:
    """--max-approach-deg: a finite angle in (0, 180], or negative for any approach."""
    v = finite_float()(text)
    if v >= 0 and not 0 < v <= 180:
        raise argparse.ArgumentTypeError(
            f"must be in (0, 180] degrees (or negative for any approach), got {text!r}"
        )
    return v


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "grasp", help="propose grasps on a point cloud (.pcd/.ply) or a part of a Gaussian scene"
    )
    p.add_argument(
        "cloud", type=Path, help="point cloud .pcd/.ply (metres), or a scene folder from build"
    )
    p.add_argument(
        "--crop",
        type=_box,
        metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
        help="box of the part to grasp (the cloud's frame)",
    )
    p.add_argument(
        "--samples",
        type=positive_int,
        default=None,
        help=f"points sampled from the part (default {GraspConfig.num_samples}; on a "
        "Gaussian scene that mode's default)",
    )
    p.add_argument(
        "--top",
        type=nonnegative_int,
        default=10,
        help="grasps to print (default %(default)s; 0: only the counts)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--image", type=Path, metavar="OUT.png", help="draw the best grasps")
    p.add_argument(
        "--camera",
        type=_floats(3),
        default=(0.0, 0.0, 0.0),
        metavar="X,Y,Z",
        help="where the cloud was seen from, to orient normals (default origin)",
    )
    p.add_argument(
        "--up",
        type=_direction,
        metavar="X,Y,Z",
        help="world up (default: the table plane's normal, else +z)",
    )
    p.add_argument(
        "--table",
        choices=("auto", "off"),
        default="auto",
        help="find the table plane (default) or not",
    )
    p.add_argument(
        "--remove-plane",
        action="store_true",
        help="without --crop: leave the table plane out of the part",
    )
    p.add_argument(
        "--max-approach-deg",
        type=_approach_deg,
        default=GraspConfig.max_approach_angle_deg,
        help="approach within this of down; negative = any (default %(default)s)",
    )
    p.add_argument("--gripper", choices=sorted(PRESETS), default="franka_hand")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.add_argument("--object", help="Gaussian scene: the object to grasp, as text ('mug')")
    p.add_argument("--part", help="Gaussian scene: the part of it to grasp ('handle')")
    p.add_argument(
        "--negatives", nargs="*", default=(), help="Gaussian scene: extra negative phrases"
    )
    p.add_argument(
        "--gt-part",
        metavar="OBJECT/PART",
        help="Gaussian scene from a simulated scan: pick the part by its ground-truth label",
    )
    p.set_defaults(func=run)
    return p


def load_target(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, dict]:
    """Scene points [N, 3], part mask [N] and extra ``propose_grasps`` arguments.

    The one place that turns the command line into a target: the Gaussian-scene query
    (``--object/--part`` on a splat .ply) plugs in here and returns the scene's means, the
    Selection as a mask, and quats/log_scales/camera positions.
    """
    if is_saved_scene(args.cloud, or_file_in_one=True):
        return _scene_target(args)
    if args.object or args.part:
        raise ValueError(
            f"{args.cloud}: --object/--part need a Gaussian scene (a `graspsplats build` folder); "
            "on a plain point cloud give the part as --crop"
        )
    pts = read_cloud(args.cloud)
    if len(pts) == 0:
        return pts, np.zeros(0, dtype=bool), {}
    cam = np.asarray(args.camera, dtype=np.float64)
    extra: dict = {"camera_positions": cam[None]}
    plane = None
    if args.table == "auto" and len(pts) >= 50:
        plane, inliers = segment_plane(pts, towards=cam)
        if inliers.mean() < 0.25:
            plane = None
    if args.crop is not None:
        c = np.asarray(args.crop)
        part = crop_mask(pts, c[:3], c[3:])
    else:
        part = np.ones(len(pts), dtype=bool)
    if plane is not None:
        height = pts @ plane[:3] + plane[3]
        if args.crop is not None or args.remove_plane:
            part &= height > 0.005  # the table itself is not the part
        extra["table_plane"] = plane
    extra["up"] = (
        tuple(args.up) if args.up else tuple(plane[:3]) if plane is not None else (0.0, 0.0, 1.0)
    )
    return pts, part, extra


def _scene_target(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, dict]:
    """A Gaussian scene: means, the part's Gaussians (text query or GT label) and what
    ``propose_on_scene`` needs (the scene, the object, the build's camera positions)."""
    from splat.ply import load_scene

    scene = load_scene(args.cloud)
    means = scene.means.detach().cpu().numpy().astype(np.float64)
    n = len(means)
    extra: dict = {"scene": scene, "camera_positions": _scene_cameras(args.cloud)}
    if args.gt_part:
        from splat.ground_truth import scene_ground_truth

        gt = scene_ground_truth(scene)
        if gt is None:
            raise ValueError(f"{args.cloud}: --gt-part needs ground-truth labels in the scene")
        part = gt.part_mask(args.gt_part)
        if part is None:
            raise ValueError(
                f"--gt-part {args.gt_part!r}: not a part of this scene; "
                f"parts: {list(gt.part_names)}"
            )
        obj = gt.object_mask(args.gt_part.split("/")[0])
        extra["object_indices"] = None if obj is None else np.flatnonzero(obj)
        extra["query"] = {"gt_part": args.gt_part, "count": int(part.sum())}
    else:
        from splat.query import SceneQuery

        if not args.object or not args.part:
            raise ValueError(
                f"{args.cloud}: a Gaussian scene needs --object and --part (or --gt-part)"
            )
        query = SceneQuery(scene)
        obj_sel = query.object(args.object, args.negatives)
        part_sel = query.part(args.part, obj_sel, args.negatives)
        part = np.zeros(n, dtype=bool)
        part[part_sel.indices.cpu().numpy()] = True
        extra["object_indices"] = obj_sel.indices.cpu().numpy()
        extra["query"] = {
            k: _selection_summary(sel) for k, sel in (("object", obj_sel), ("part", part_sel))
        }
    extra["up"] = tuple(args.up) if args.up else (0.0, 0.0, 1.0)
    return means, part, extra


def _selection_summary(sel) -> dict:
    """A query's count, time and, when empty, its reason, stage and suggestion."""
    out = {"count": len(sel), "seconds": sel.seconds, "reason": sel.reason}
    if sel.info.get("stage"):
        tip = sel.info.get("suggestion")
        out.update(stage=sel.info["stage"], suggestion=None if tip is None else tip.to_dict())
    return out


def _scene_cameras(scene_dir: Path) -> np.ndarray | None:
    """Camera centres [C, 3] of the data set the scene was built from, when it is found."""
    from splat.build import REPORT_NAME, read_build_report

    folder = scene_dir if scene_dir.is_dir() else scene_dir.parent
    if not (folder / REPORT_NAME).exists():
        return None
    ds = Path(read_build_report(folder).get("dataset") or "")
    for cand in (ds, folder.parent / ds, folder.parent / ds.name):
        index = cand / "dataset.json"
        if str(ds) and index.is_file():
            frames = json.loads(index.read_text()).get("frames", [])
            cams = [np.asarray(f["T_world_cam"], dtype=np.float64)[:3, 3] for f in frames]
            return np.stack(cams) if cams else None
    return None


def run(args: argparse.Namespace) -> int:
    from grasp.sampler import propose_grasps

    pts, part, extra = load_target(args)
    query = extra.pop("query", None)
    up = extra.pop("up", (0.0, 0.0, 1.0))
    max_deg = (
        None
        if args.max_approach_deg is None or args.max_approach_deg < 0
        else (args.max_approach_deg)
    )
    config = replace(
        GraspConfig(),
        gripper=PRESETS[args.gripper],
        num_samples=max(1, args.samples or GraspConfig.num_samples),
        up=tuple(float(u) for u in up),
        max_approach_angle_deg=max_deg,
        seed=args.seed,
    )
    scene = extra.pop("scene", None)
    if scene is not None:
        from grasp.config import SCENE_GRASP_CONFIG
        from grasp.scene_grasps import propose_on_scene

        config = replace(
            SCENE_GRASP_CONFIG,
            gripper=config.gripper,
            num_samples=max(1, args.samples or SCENE_GRASP_CONFIG.num_samples),
            up=config.up,
            max_approach_angle_deg=config.max_approach_angle_deg,
            seed=config.seed,
        )
        result = propose_on_scene(
            scene,
            np.flatnonzero(part),
            object_indices=extra.get("object_indices"),
            camera_positions=extra.get("camera_positions"),
            estimate_table=args.table == "auto",
            config=config,
        )
    else:
        result = propose_grasps(pts, part, config=config, **extra)
    if args.image:
        from grasp.draw import render_grasps

        render_grasps(
            args.image,
            pts,
            result.grasps,
            part_mask=part,
            config=config.gripper,
            up=up,
            title=f"{args.cloud.name}: {len(result.grasps)} grasps",
        )
    out = result.to_dict(top=args.top)
    if query is not None:
        out["query"] = query
        why = query.get("part", {}).get("reason") if not part.any() else None
        if why and not result.grasps:  # the query dropped everything: its stage and tip
            out["reason"] = f"query: {why}"
            out["stage"] = f"query: {query['part'].get('stage')}"
            out["suggestion"] = query["part"].get("suggestion")
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    print(
        f"{len(pts)} points, {int(part.sum())} in the part; "
        f"{len(result.grasps)} grasps in {result.timings.get('total', 0.0) * 1000:.1f} ms"
    )
    if result.reason:
        print(f"no grasp: {result.reason}")
    print(f"{'#':>3} {'score':>6} {'width_mm':>8}  {'centre (m)':<26} approach")
    for k, g in enumerate(result.grasps[: args.top]):
        c, a = g.p_world, g.approach
        print(
            f"{k:>3} {g.score:6.3f} {g.width_m * 1000:8.1f}  "
            f"{c[0]:+.3f},{c[1]:+.3f},{c[2]:+.3f}{'':5} {a[0]:+.2f},{a[1]:+.2f},{a[2]:+.2f}"
        )
    print("counts: " + ", ".join(f"{k} {v}" for k, v in result.counts.items()))
    return 0
