"""gsplat (CUDA) backend; gsplat is imported only when this backend is chosen."""

from __future__ import annotations

import torch
from torch import Tensor

from splat.raster.config import RasterConfig

_GSPLAT_CONSTANTS = {
    "alpha_threshold": 1.0 / 255.0,
    "max_alpha": 0.999,
    "transmittance_cutoff": 1e-4,
}


def gsplat_unavailable_reason(device: torch.device) -> str | None:
    """Why gsplat cannot render on ``device`` (None when it can)."""
    if device.type != "cuda" or not torch.cuda.is_available():
        return f"gsplat needs CUDA tensors and a CUDA device (got device {device})"
    try:
        import gsplat  # noqa: F401
    except ImportError as e:
        return f"gsplat is not importable ({e}); install the 'gpu' extra"
    return None


def render_gsplat(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4]
    log_scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, C] channels to composite (rgb, then features)
    K: Tensor,  # [3, 3]
    T_cam_world: Tensor,  # [4, 4]
    width: int,
    height: int,
    config: RasterConfig,
    background: Tensor | None,  # [C]
) -> tuple[Tensor, Tensor, Tensor, Tensor]:  # [H,W,C], [H,W] depth, [H,W] alpha, [N,2] radii
    reason = gsplat_unavailable_reason(means.device)
    if reason is not None:
        raise ValueError(f"backend='gsplat' is unavailable: {reason}; use backend='torch'")
    for name, value in _GSPLAT_CONSTANTS.items():
        if abs(getattr(config, name) - value) > 1e-12:
            raise ValueError(
                f"backend='gsplat' hard-codes RasterConfig.{name}={value}; "
                f"got {getattr(config, name)}; use backend='torch' for other values"
            )
    if config.max_radius_px is not None:
        raise ValueError("backend='gsplat' has no max_radius_px; use backend='torch'")
    import gsplat

    bg = None
    if background is not None:
        # The ED channel gsplat appends must composite over 0, not over a colour.
        bg = torch.cat([background, background.new_zeros(1)])[None]
    render, alphas, meta = gsplat.rasterization(
        means,
        quats,
        torch.exp(log_scales),
        opacities,
        colors,
        T_cam_world[None],
        K[None],
        width,
        height,
        near_plane=config.near,
        far_plane=config.far,
        eps2d=config.eps2d,
        tile_size=config.tile_size,
        packed=False,
        render_mode="RGB+ED",
        backgrounds=bg,
        rasterize_mode="classic",
    )
    radii = meta["radii"][0]
    if radii.dim() == 1:  # gsplat < 1.5 returns one radius per Gaussian
        radii = radii[:, None].expand(-1, 2)
    return render[0, ..., :-1], render[0, ..., -1], alphas[0, ..., 0], radii.to(torch.int32)
