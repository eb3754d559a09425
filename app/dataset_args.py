"""Command-line option helpers shared by commands: argparse ``type=`` functions for numbers
that refuse bad values (a one-line argparse error naming the option, before any work), and
the options that pick and load the frames of a data set."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

from app.terminal import progress_bar


def int_at_least(lo: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``lo``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}")
        return v

    parse.__name__ = f"int_at_least_{lo}"
    return parse


def finite_float(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Callable[[str], float]:
    """An argparse type: a finite float within ``[lo, hi]`` (an end left out when ``*_open``)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise argparse.ArgumentTypeError(
                f"must be {'>' if lo_open else '>='} {lo:g}, got {text!r}"
            )
        if hi is not None and (v >= hi if hi_open else v > hi):
            raise argparse.ArgumentTypeError(
                f"must be {'<' if hi_open else '<='} {hi:g}, got {text!r}"
            )
        return v

    parse.__name__ = "finite_float"
    return parse


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)
positive_float = finite_float(0.0, lo_open=True)
nonnegative_float = finite_float(0.0)


def add_dataset_selection(p: argparse.ArgumentParser) -> None:
    """--stride, --max-frames, --color and --depth-trunc, as ``load_dataset_args`` reads them."""
    p.add_argument("--stride", type=positive_int, default=1, help="take every N-th frame (1)")
    p.add_argument("--max-frames", type=positive_int, default=None, help="at most this many frames")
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
        "--depth-trunc",
        type=positive_float,
        default=None,
        help="treat depth beyond this [m] as invalid",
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
