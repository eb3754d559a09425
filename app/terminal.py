"""Terminal progress for the command line (library code reports through callbacks)."""

from __future__ import annotations

import sys


def progress_bar(stage: str, done: int, total: int) -> None:
    """A :data:`robot_io.progress.ProgressFn` that draws a one-line bar on stderr."""
    width = 30
    frac = done / total if total else 1.0
    bar = "#" * int(frac * width)
    end = "\n" if done >= total else ""
    print(f"\r{stage:>10} [{bar:<{width}}] {done}/{total}", end=end, file=sys.stderr, flush=True)
