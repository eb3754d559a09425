"""One module per ``graspsplats bench`` target: ``add_arguments(parser)`` and ``run(args) -> dict``.

Each benchmark prints a table and writes its figures as JSON (``--json PATH``); see
``app.commands.bench``. The package :mod:`app.benches.eval` holds what only the benchmarks
use to judge results (ground-truth grasp checks, the point-based baseline); it is no target.
"""
