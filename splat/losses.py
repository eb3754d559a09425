"""Photometric and depth losses over (optionally masked) pixels."""

from __future__ import annotations

import torch


def masked_l1(
    pred: torch.Tensor,  # [H,W] or [H,W,C]
    target: torch.Tensor,  # same shape as pred
    mask: torch.Tensor | None = None,  # [H,W] bool; None = all pixels
) -> torch.Tensor:  # [] scalar
    """Mean absolute error over the masked pixels (and channels); 0 when none is masked,
    so a view without valid pixels contributes nothing rather than NaN."""
    err = (pred - target).abs()
    if err.ndim == 3:
        err = err.mean(-1)
    if mask is None:
        return err.mean()
    count = mask.sum()
    return (err * mask).sum() / count.clamp(min=1)


def rgb_depth_loss(
    rgb: torch.Tensor,  # [H,W,3] rendered, [0,1]
    depth: torch.Tensor,  # [H,W] rendered expected depth [m]
    gt_rgb: torch.Tensor,  # [H,W,3] [0,1]
    gt_depth: torch.Tensor,  # [H,W] [m], 0 = invalid
    *,
    lambda_rgb: float = 0.8,
    lambda_depth: float = 1.0,
    pixel_mask: torch.Tensor | None = None,  # [H,W] bool
) -> tuple[torch.Tensor, dict[str, float]]:
    """``λ_rgb·L1(rgb) + λ_depth·L1(depth)``; depth only where the sensor gave a value.

    Returns the loss and its parts (floats, for logging).
    """
    valid = gt_depth > 0
    if pixel_mask is not None:
        valid = valid & pixel_mask
    l_rgb = masked_l1(rgb, gt_rgb, pixel_mask)
    l_depth = masked_l1(depth, gt_depth, valid)
    loss = lambda_rgb * l_rgb + lambda_depth * l_depth
    return loss, {"rgb": float(l_rgb.detach()), "depth": float(l_depth.detach())}
