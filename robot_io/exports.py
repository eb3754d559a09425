"""A package's public names, imported from their modules on first use (PEP 562).

A package ``__init__`` that imported every module up front made ``import robot_io.progress``
(one type alias) cost cv2 and the data-set readers, and ``from grasp import GraspConfig``
cost numba and scipy: the CLI paid for them before parsing its arguments.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any


def lazy_exports(package: str, exports: dict[str, str]) -> Callable[[str], Any]:
    """The module ``__getattr__`` of ``package``: ``exports`` maps a public name to the module
    that defines it, imported when the name is first read."""

    def attribute(name: str) -> Any:
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return attribute
