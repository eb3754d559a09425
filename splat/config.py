"""``SplatConfig``: every knob of scene initialisation and optimisation, one default each.

Defaults are the paper's / released code's where they give one (learning rates, loss
weights, initial opacity, 3-NN scales) and otherwise chosen so that a build on a 2-core CPU
with the pure-PyTorch rasteriser finishes in about a minute (training width, iterations,
Gaussian budget). ``SplatConfig.for_device("cuda")`` gives the paper-sized settings.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import TypeVar

C = TypeVar("C")


def with_overrides(config: C, **kw: object) -> C:
    """A copy of the dataclass ``config`` with the given fields replaced; ``None`` values
    are ignored, so unset command-line options keep the defaults. Every config with a
    ``with_overrides`` method (SplatConfig, TrackConfig) answers through this one."""
    names = {f.name for f in fields(config)}  # type: ignore[arg-type]
    unknown = sorted(set(kw) - names)
    if unknown:
        raise ValueError(f"{type(config).__name__} has no field(s) {unknown}")
    return replace(config, **{k: v for k, v in kw.items() if v is not None})  # type: ignore[type-var]


# Fields renamed so that their names carry their units: old name -> new name. Settings
# written before the rename (the benches' kept-scene keys) are read through
# :func:`renamed_fields`, so kept scenes stay reusable.
RENAMED_FIELDS = {
    "init_voxel_size": "init_voxel_m",
    "init_object_min_height": "init_object_min_height_m",
    "depth_min": "depth_min_m",
    "depth_max": "depth_max_m",
    "near": "near_m",
    "far": "far_m",
    "prune_scale": "prune_scale_fraction",
}


def renamed_fields(values: dict[str, object]) -> dict[str, object]:
    """A stored ``asdict(SplatConfig)`` with the old field names mapped to the new ones."""
    return {RENAMED_FIELDS.get(k, k): v for k, v in values.items()}


@dataclass(frozen=True)
class SplatConfig:
    """Configuration of :func:`splat.init.initialise` and :func:`splat.optimise.optimise`."""

    # --- scene -------------------------------------------------------------------------
    latent_dim: int = 16
    """Per-Gaussian latent feature size (paper: 16; released code: 32)."""

    # --- initialisation ----------------------------------------------------------------
    init: str = "depth"
    """``"depth"``: back-project every frame's depth (paper §3); ``"random"``: uniform in the
    back-projected bounding box (for the ablation)."""
    init_stride: int = 4
    """Pixel stride when back-projecting depth (speed; the voxel grid fuses the rest)."""
    max_gaussians: int = 20_000
    """Budget: the voxel size is chosen so that at most this many Gaussians survive."""
    init_voxel_m: float = 0.0
    """Smallest voxel edge used to fuse back-projected points; 0 = only the budget."""
    init_object_voxel_ratio: float = 1.0
    """Voxel edge for points above the support plane (objects) as a fraction of the edge
    used on the plane (table); < 1 moves the budget from the table onto the objects, so
    small parts get more Gaussians. 1 = one grid for everything."""
    init_object_min_height_m: float = 0.005
    """Points at least this far above the RANSAC support plane count as objects for
    ``init_object_voxel_ratio``."""
    depth_min_m: float = 0.05
    """Depth below this is ignored at initialisation."""
    depth_max_m: float = 8.0
    """Depth beyond this is ignored at initialisation (far, noisy returns)."""
    init_opacity: float = 0.1
    """Initial opacity of every Gaussian (3DGS / released code: 0.1)."""
    init_knn: int = 3
    """Initial scale = mean distance to this many nearest neighbours (3DGS: 3)."""

    # --- optimisation --------------------------------------------------------------------
    iterations: int = 600
    """Adam steps (paper/released code: 3000 on a GPU)."""
    train_max_width: int = 96
    """Training images are area-downscaled to at most this width [px] (released: 800)."""
    batch_views: int = 1
    """Views rendered per step (losses averaged)."""
    lr_means: float = 1.6e-4
    """Initial position learning rate, times the scene extent (3DGS: 1.6e-4)."""
    lr_means_final: float = 1.6e-6
    """Final position learning rate, times the scene extent; exponential decay (3DGS)."""
    lr_colors: float = 0.01
    """Learning rate of the colour (SH DC) coefficients (3DGS: 0.0025; 4x here because the
    CPU schedule is 5x shorter; on 7-Scenes +0.7 dB held-out at 300 steps)."""
    lr_latents: float = 0.0025
    """Learning rate of the latent features (released code: 0.0025)."""
    lr_opacity: float = 0.1
    """Learning rate of the opacity logits (3DGS: 0.05; 2x for the short CPU schedule)."""
    lr_scales: float = 0.01
    """Learning rate of the log-scales (3DGS: 0.005; 2x for the short CPU schedule)."""
    lr_quats: float = 0.001
    """Learning rate of the quaternions (3DGS: 0.001)."""
    lr_decoder: float = 1e-3
    """Learning rate of the feature decoder, when a feature loss is given (released: 1e-3)."""
    lambda_rgb: float = 0.8
    """Weight of the L1 colour loss (released code: 0.8)."""
    lambda_depth: float = 1.0
    """Weight of the L1 depth loss on pixels with valid depth (released code: 1.0)."""
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Colour behind all Gaussians."""
    near_m: float = 0.01
    """Near plane."""
    far_m: float = 100.0
    """Far plane."""
    backend: str = "auto"
    """Rasteriser: ``"auto"`` (gsplat on CUDA, else PyTorch), ``"torch"``, ``"gsplat"``."""

    # --- densification / pruning (off by default: it costs CPU time) ---------------------
    densify: bool = False
    """Clone Gaussians with large position gradients and prune transparent ones."""
    densify_from: int = 100
    """First iteration at which densification / pruning runs."""
    densify_until: int = 450
    """Last iteration at which densification / pruning runs."""
    densify_every: int = 100
    """Interval [iterations] between densification / pruning passes."""
    densify_grad_threshold: float = 2e-4
    """Mean position-gradient norm above which a Gaussian is cloned."""
    prune_opacity: float = 0.005
    """Gaussians with opacity below this are pruned."""
    prune_scale_fraction: float = 0.1
    """Gaussians larger than this fraction of the scene extent are pruned."""

    # --- evaluation ----------------------------------------------------------------------
    heldout_every: int = 8
    """Frames k-1, 2k-1, ... (every k-th) are held out for evaluation; 0 = none."""

    def __post_init__(self) -> None:
        checks = {
            "latent_dim": self.latent_dim >= 0,
            "init": self.init in ("depth", "random"),
            "init_stride": self.init_stride >= 1,
            "max_gaussians": self.max_gaussians >= 1,
            "init_voxel_m": self.init_voxel_m >= 0,
            "init_object_voxel_ratio": 0 < self.init_object_voxel_ratio <= 1,
            "init_object_min_height_m": self.init_object_min_height_m >= 0,
            "depth_min_m": 0 <= self.depth_min_m < self.depth_max_m,
            "init_opacity": 0 < self.init_opacity < 1,
            "init_knn": self.init_knn >= 1,
            "iterations": self.iterations >= 0,
            "train_max_width": self.train_max_width >= 8,
            "batch_views": self.batch_views >= 1,
            "backend": self.backend in ("auto", "torch", "numba", "gsplat", "reference"),
            "heldout_every": self.heldout_every >= 0 and self.heldout_every != 1,
            "densify_every": self.densify_every >= 1,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{n}={getattr(self, n)!r}" for n in bad)
            raise ValueError(f"SplatConfig: invalid value(s): {values}")

    def with_overrides(self, **kw: object) -> SplatConfig:
        """A copy with the given fields replaced; ``None`` values are ignored (CLI helper)."""
        return with_overrides(self, **kw)

    @staticmethod
    def for_device(device: str) -> SplatConfig:
        """Defaults for ``device``: CPU-sized here, paper-sized (3DGS learning rates) on CUDA."""
        if str(device).startswith("cuda"):
            return SplatConfig(
                iterations=3000,
                train_max_width=800,
                max_gaussians=300_000,
                init_stride=2,
                lr_colors=0.0025,
                lr_opacity=0.05,
                lr_scales=0.005,
            )
        return SplatConfig()
