"""GraspSplats splat layer."""

from __future__ import annotations

from robot_io.exports import lazy_exports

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
__getattr__ = lazy_exports(__name__, _EXPORTS)
