"""``python -m app.warmup``: compile the numba kernels once, before the first demo does.

numba's cache (``cache=True``) is written beside the sources, in ``__pycache__``: a fresh
clone has none, so the rasteriser's kernels (forward and backward) and the grasp sampler's
compile on first use, inside the first build of ``make demo`` (measured here: 48 s of CPU,
2.8 min of wall on two loaded cores), with nothing on screen to say why. ``make setup``
runs this once per change of a kernel's source, one line per stage; with a warm cache it
only loads them (4.5 s of CPU, most of it importing torch).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


def _raster() -> None:
    from splat.raster import warm_up

    warm_up(backward=True)  # forward and backward: the build's optimiser runs both


def _grasp() -> None:
    from grasp.sampler import warm_up

    warm_up()


# (what, how): every module with numba kernels has its stage here (tests/app/test_startup.py
# checks that a build's and a grasp's work needs no kernel these did not prepare).
STAGES: tuple[tuple[str, Callable[[], None]], ...] = (
    ("rasteriser (splat.raster.numba_backend)", _raster),
    ("grasp sampler (grasp.kernels)", _grasp),
)


def warm_up(stream: TextIO | None = None) -> dict[str, float]:
    """Compile (or load from numba's cache) every kernel; seconds per stage. ``stream``
    gets a line before and after each stage (None: stderr)."""
    out = stream or sys.stderr
    seconds: dict[str, float] = {}
    for what, run in STAGES:
        out.write(f"numba: the {what} kernels (compiled once per clone, then cached) ...")
        out.flush()
        t0 = time.perf_counter()
        run()
        seconds[what] = time.perf_counter() - t0
        out.write(f" {seconds[what]:.1f} s\n")
        out.flush()
    return seconds


if __name__ == "__main__":
    warm_up()
