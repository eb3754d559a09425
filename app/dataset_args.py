"""Command-line options that pick and load the frames of a data set (shared by commands)."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.terminal import progress_bar


def add_dataset_selection(p: argparse.ArgumentParser) -> None:
    """--stride, --max-frames, --color and --depth-trunc, as ``load_dataset_args`` reads them."""
    p.add_argument("--stride", type=int, default=1, help="take every N-th frame (1)")
    p.add_argument("--max-frames", type=int, default=None, help="at most this many frames")
    p.add_argument(
        "--color",
        choices=("registered", "kinect-v1"),
        default="registered",
        help=(
            "how colour relates to depth in a 7-Scenes layout: registered (one K), or "
            "kinect-v1 (Microsoft 7-Scenes: a separate RGB camera, fx 525; depth is "
            "reprojected into it)"
        ),
    )
    p.add_argument(
        "--depth-trunc", type=float, default=None, help="treat depth beyond this [m] as invalid"
    )


def load_dataset_args(args: argparse.Namespace, path: Path, *, progress=progress_bar):
    """Load ``path`` (any supported layout) with the selection options of the command line."""
    from robot_io.importers import load_any

    return load_any(
        path,
        stride=args.stride,
        max_frames=args.max_frames,
        depth_trunc_m=args.depth_trunc,
        color=args.color,
        progress=progress,
    )
