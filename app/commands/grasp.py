"""``graspsplats grasp CLOUD|SCENE``: antipodal grasp proposals, as JSON or a table.

On a Gaussian scene (a ``graspsplats build`` folder) ``--object``/``--part`` pick the part
by text and every Gaussian of the scene is used for collision.

The crop box (``--crop``) is the part to grasp; the whole cloud is used for collision.
Without ``--crop`` the whole cloud (less the table plane with ``--remove-plane``) is the part.
The dominant plane, when it holds a quarter of the cloud, is taken as the table: its normal
(facing the camera) is "up" for the approach preference, and no gripper box may go below it.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from grasp import GraspConfig, propose_grasps
from grasp.cloud import crop_mask, read_cloud, segment_plane
from grasp.gripper import PRESETS


def _floats(n: int):
    def parse(text: str) -> tuple[float, ...]:
        vals = tuple(float(v) for v in text.split(","))
        if len(vals) != n:
            raise argparse.ArgumentTypeError(f"expected {n} comma-separated numbers, got {text!r}")
        return vals

    return parse


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "grasp", help="propose grasps on a point cloud (.pcd/.ply) or a part of a Gaussian scene"
    )
    p.add_argument(
        "cloud", type=Path, help="point cloud .pcd/.ply (metres), or a scene folder from build"
    )
    p.add_argument(
        "--crop",
        type=_floats(6),
        metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
        help="box of the part to grasp (the cloud's frame)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=GraspConfig.num_samples,
        help="points sampled from the part (default %(default)s)",
    )
    p.add_argument("--top", type=int, default=10, help="grasps to print (default %(default)s)")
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
        type=_floats(3),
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
        type=float,
        default=GraspConfig.max_approach_angle_deg,
        help="approach within this of down; negative = any (default %(default)s)",
    )
    p.add_argument("--gripper", choices=sorted(PRESETS), default="franka_hand")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--object", help="Gaussian scene: the object to grasp, as text ('mug')")
    p.add_argument("--part", help="Gaussian scene: the part of it to grasp ('handle')")
    p.add_argument(
        "--negatives", nargs="*", default=(), help="Gaussian scene: extra negative phrases"
    )
    p.set_defaults(func=run)
    return p


def load_target(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, dict]:
    """Scene points [N, 3], part mask [N] and extra ``propose_grasps`` arguments.

    The one place that turns the command line into a target: the Gaussian-scene query
    (``--object/--part`` on a splat .ply) plugs in here and returns the scene's means, the
    Selection as a mask, and quats/log_scales/camera positions.
    """
    if _is_scene(args.cloud):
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


def _is_scene(path: Path) -> bool:
    from splat.ply import JSON_NAME

    return (path / JSON_NAME).is_file() if path.is_dir() else path.with_name(JSON_NAME).is_file()


def _scene_target(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, dict]:
    """The text query on a Gaussian scene: means, the part's Gaussians and their shapes."""
    from splat.ply import load_scene
    from splat.query import SceneQuery

    if not args.object or not args.part:
        raise ValueError(f"{args.cloud}: a Gaussian scene needs both --object and --part")
    scene = load_scene(args.cloud)
    query = SceneQuery(scene)
    obj = query.object(args.object, args.negatives)
    part_sel = query.part(args.part, obj, args.negatives)
    means = scene.means.detach().cpu().numpy().astype(np.float64)
    part = np.zeros(len(means), dtype=bool)
    part[part_sel.indices.cpu().numpy()] = True
    extra: dict = {
        "quats": scene.quats.detach().cpu().numpy(),
        "log_scales": scene.log_scales.detach().cpu().numpy(),
        "query": {
            "object": {"count": len(obj), "seconds": obj.seconds, "reason": obj.reason},
            "part": {
                "count": len(part_sel),
                "seconds": part_sel.seconds,
                "reason": part_sel.reason,
            },
        },
    }
    # The support plane is the scene's dominant plane; its normal faces up.
    plane, inliers = segment_plane(means, towards=means.mean(axis=0) + np.array([0.0, 0.0, 10.0]))
    if inliers.mean() >= 0.25:
        extra["table_plane"] = plane
    extra["up"] = tuple(args.up) if args.up else (0.0, 0.0, 1.0)
    return means, part, extra


def run(args: argparse.Namespace) -> int:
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
        num_samples=max(1, args.samples),
        up=tuple(float(u) for u in up),
        max_approach_angle_deg=max_deg,
        seed=args.seed,
    )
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
        why = query["part"]["reason"] if not part.any() else None
        if why and not result.grasps:
            out["reason"] = f"query: {why}"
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
