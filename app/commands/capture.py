"""``graspsplats capture``: scan the simulated FR3 tabletop and write a data set."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from app.dataset_args import nonnegative_float, nonnegative_int
from app.terminal import progress_bar


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("capture", help="scan the simulated tabletop through franky into a data set")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scene", type=Path, help="scene spec JSON (see README: Writing a scene)")
    src.add_argument(
        "--seed", type=nonnegative_int, default=None, help="random arrangement from a seed (0)"
    )
    p.add_argument("--frames", type=int, default=30, help="wrist-camera frames to capture (30)")
    p.add_argument("--out", type=Path, required=True, help="data set folder to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing data set")
    p.add_argument(
        "--depth-noise", type=nonnegative_float, default=0.0, help="depth noise std-dev [m] (0)"
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from robot_io.scan import ScanConfig
    from robot_io.sim.session import capture_dataset
    from robot_io.sim.spec import load_spec, random_spec
    from robot_io.sim.world import SimConfig

    if args.frames < 2:
        raise ValueError(f"--frames must be at least 2, got {args.frames}")
    spec = load_spec(args.scene) if args.scene else random_spec(args.seed or 0)
    report = capture_dataset(
        spec,
        args.out,
        scan=replace(ScanConfig(), frames=args.frames),
        sim=replace(SimConfig(), depth_noise_m=args.depth_noise),
        overwrite=args.overwrite,
        progress=progress_bar,
    )
    s = report.seconds
    print(
        f"wrote {report.frames} frames of {spec.name!r} to {report.path} in {s['total']:.1f} s "
        f"(start {s['start']:.1f} s, scan {s['scan']:.1f} s, save {s['save']:.1f} s)"
    )
    return 0
