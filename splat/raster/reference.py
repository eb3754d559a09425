"""Brute-force rasteriser: every Gaussian at every pixel, one global depth sort.

Plain code for tiny images, kept as the ground truth the fast backend is tested against.
It applies exactly the same cut-offs as the tile backends (screen radius, alpha threshold,
alpha clamp, transmittance stop), so the two agree to rounding.
"""

from __future__ import annotations

import torch
from torch import Tensor

from splat.raster.config import RasterConfig
from splat.raster.project import Projected

MAX_PAIRS = 4_000_000
"""Refuse work above this many (pixel, Gaussian) pairs: the reference is O(pixels × N)."""


def composite_reference(
    proj: Projected,
    opacities: Tensor,  # [N]
    colors: Tensor,  # [N, C] channels to composite
    width: int,
    height: int,
    config: RasterConfig,
    background: Tensor | None,  # [C]
) -> tuple[Tensor, Tensor]:  # [H, W, C] colour, [H, W] alpha
    visible = (proj.radii > 0).all(dim=-1).nonzero().squeeze(-1)
    order = visible[torch.argsort(proj.depths[visible], stable=True)]
    n_pix = width * height
    if order.numel() * n_pix > MAX_PAIRS:
        raise ValueError(
            f"the reference rasteriser is brute force: {order.numel()} visible Gaussians x "
            f"{n_pix} pixels is too many; use backend='torch'"
        )
    dtype = proj.means2d.dtype
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=colors.device) + 0.5,
        torch.arange(width, dtype=dtype, device=colors.device) + 0.5,
        indexing="ij",
    )
    px = xs.reshape(-1, 1)  # [P, 1]
    py = ys.reshape(-1, 1)
    mean = proj.means2d[order]
    a, b, c = proj.conics[order].unbind(-1)
    radii = proj.radii[order].to(dtype)
    dx = px - mean[:, 0]  # [P, Nv]
    dy = py - mean[:, 1]
    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    alpha = torch.clamp(opacities[order] * torch.exp(-sigma), max=config.max_alpha)
    in_box = (dx.abs() <= radii[:, 0]) & (dy.abs() <= radii[:, 1])
    keep = in_box & (sigma >= 0) & (alpha >= config.alpha_threshold)
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    T_after = torch.cumprod(1.0 - alpha, dim=1)
    T_before = torch.cat([torch.ones_like(T_after[:, :1]), T_after[:, :-1]], dim=1)
    # Front to back, a pixel stops before the Gaussian that would push T to the cut-off;
    # T only falls, so "not yet stopped" is the same as "T after this one is above it".
    alive = T_after > config.transmittance_cutoff
    w = alpha * T_before * alive
    out = w @ colors[order]  # [P, C]
    acc = w.sum(dim=1)
    if background is not None:
        out = out + (1.0 - acc)[:, None] * background
    return out.reshape(height, width, -1), acc.reshape(height, width)


__all__ = ["MAX_PAIRS", "composite_reference"]
