"""One module per ``graspsplats bench`` target: ``add_arguments(parser)`` and ``run(args) -> dict``.

Each benchmark prints a table and writes its figures as JSON (``--json PATH``); see
``app.commands.bench``. The package :mod:`app.benches.eval` holds what only the benchmarks
use to judge results (ground-truth grasp checks, the point-based baseline); it is no target.
A target's module is imported only when the command line chooses it (its one-line help is
its docstring's first line, read from the source); at its top it imports light modules
only, so that ``graspsplats bench TARGET --help`` stays quick.
"""
