"""Terminal progress for the command line (library code reports through callbacks)."""

from __future__ import annotations

import sys
import time

from robot_io.progress import ProgressFn


def terminal_progress(stream=None) -> ProgressFn:
    """A ProgressFn drawing ``stage [#####-----] done/total`` on one terminal line."""
    state = {"stage": None, "t": 0.0}

    def show(stage: str, done: int, total: int) -> None:
        out = stream or sys.stderr  # looked up per call: tests and redirects swap it
        now = time.perf_counter()
        if stage != state["stage"]:
            if state["stage"] is not None:
                out.write("\n")
            state["stage"], state["t0"] = stage, now
        elif done < total and now - state["t"] < 0.1:
            return  # keep terminal output cheap
        state["t"] = now
        width = 30
        filled = int(width * done / max(total, 1))
        bar = "#" * filled + "-" * (width - filled)
        out.write(f"\r{stage:>9} [{bar}] {done}/{total} {now - state['t0']:.1f}s")
        if done >= total:
            out.write("\n")
            state["stage"] = None
        out.flush()

    return show


# One shared bar for commands that report a single stage at a time.
progress_bar: ProgressFn = terminal_progress()
