"""``graspsplats grasp CLOUD``: antipodal grasp proposals on a point cloud, as JSON or a table.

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
    p = sub.add_parser("grasp", help="propose grasps on a point cloud (.pcd/.ply)")
    p.add_argument("cloud", type=Path, help="point cloud .pcd or .ply (metres)")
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
    # Hook for the Gaussian-scene path (a later issue): SCENE.ply + --object/--part query.
    p.add_argument("--object", help="(Gaussian scene only; not available yet) object query")
    p.add_argument("--part", help="(Gaussian scene only; not available yet) part query")
    p.set_defaults(func=run)
    return p


def load_target(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, dict]:
    """Scene points [N, 3], part mask [N] and extra ``propose_grasps`` arguments.

    The one place that turns the command line into a target: the Gaussian-scene query
    (``--object/--part`` on a splat .ply) plugs in here and returns the scene's means, the
    Selection as a mask, and quats/log_scales/camera positions.
    """
    if args.object or args.part:
        raise RuntimeError(
            "--object/--part need a Gaussian scene and the query, which are not wired in yet; "
            "use --crop on a point cloud"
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


def run(args: argparse.Namespace) -> int:
    pts, part, extra = load_target(args)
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
