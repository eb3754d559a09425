"""A saved scene folder: its file names, and whether a path is one. No torch here, so that
a command can tell a scene from a point cloud before it decides what to import
(``graspsplats grasp`` on a .pcd never needs torch); :mod:`splat.ply` reads and writes the
files."""

from __future__ import annotations

import os
from pathlib import Path

PLY_NAME, JSON_NAME = "scene.ply", "scene.json"
OBJECTS_NAME = "objects.json"  # the object list (splat.scene_objects); absent = none listed


def is_saved_scene(path: str | os.PathLike[str], *, or_file_in_one: bool = False) -> bool:
    """True when ``path`` is a scene folder (it holds ``scene.json``); with
    ``or_file_in_one``, also when it is a file beside a ``scene.json`` (its ``scene.ply``),
    which :func:`splat.ply.load_scene` reads the same way."""
    path = Path(path)
    if path.is_dir():
        return (path / JSON_NAME).is_file()
    return or_file_in_one and path.with_name(JSON_NAME).is_file()
