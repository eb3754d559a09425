"""Progress reporting: library code calls a callback, never prints."""

from __future__ import annotations

from collections.abc import Callable

# progress(stage, done, total): ``stage`` is a short label ("scan", "optimise", ...);
# ``done`` of ``total`` units are complete.
ProgressFn = Callable[[str, int, int], None]


def no_progress(stage: str, done: int, total: int) -> None:
    """The default callback: ignore progress."""
