"""One module per ``graspsplats bench`` target: ``add_arguments(parser)`` and ``run(args) -> dict``.

Each benchmark prints a table and writes its figures as JSON (``--json PATH``); see
``app.commands.bench``.
"""
