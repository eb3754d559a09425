"""The operator page's saved scenes: one folder per scene under one root (``--scenes-dir``).

The page never takes a typed path: Save takes a plain name, Load one of the names listed
here. A name is one path component of letters, digits, ``_``, ``-`` and ``.`` (not first),
so nothing it names lies outside the root, and a symbolic link in the root is refused
rather than followed.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from splat.scene_folder import JSON_NAME

DEFAULT_ROOT = Path("graspsplats-scenes")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


class SceneNameError(ValueError):
    """A scene name that the store does not take; the message says why."""


@dataclass(frozen=True)
class SceneStore:
    """Scene folders under ``root`` (created on the first save)."""

    root: Path = DEFAULT_ROOT

    def names(self) -> list[str]:
        """The saved scenes, sorted: folders (not links) that hold a ``scene.json``."""
        if not self.root.is_dir():
            return []
        return sorted(
            p.name
            for p in self.root.iterdir()
            if _NAME.fullmatch(p.name)
            and not p.is_symlink()
            and p.is_dir()
            and (p / JSON_NAME).is_file()
        )

    def path_for_save(self, name: str) -> Path:
        """Where a scene saved as ``name`` goes."""
        name = (name or "").strip()
        if not _NAME.fullmatch(name):
            raise SceneNameError(
                f"scene name {name!r}: use 1-64 letters, digits, '_', '-' or '.', not starting "
                "with '.' (scenes are saved in the scenes folder, not at a typed path)"
            )
        path = self.root / name
        if path.is_symlink():
            raise SceneNameError(f"scene name {name!r}: {path} is a link; choose another name")
        return path

    def path_for_load(self, name: str) -> Path:
        """The folder of the saved scene ``name`` (one of :meth:`names`)."""
        if name not in self.names():
            raise SceneNameError(
                f"scene {name!r} is not a saved scene in {self.root} (choose one from the list)"
            )
        return self.root / name
