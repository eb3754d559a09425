"""GraspSplats splat layer."""

from __future__ import annotations

import importlib
from typing import Any

# Public names -> defining module, imported on first use so that `import splat` stays light
# (no open3d, gsplat or rasteriser import until something needs them).
_EXPORTS = {
    "GaussianScene": "splat.scene",
    "SplatConfig": "splat.config",
    "save_scene": "splat.ply",
    "load_scene": "splat.ply",
    "initialise": "splat.init",
    "optimise": "splat.optimise",
    "OptimiseResult": "splat.optimise",
    "build_scene": "splat.build",
    "write_build": "splat.build",
    "BuildResult": "splat.build",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'splat' has no attribute {name!r}")
