"""Quality figures of a rendered view against a held-out frame."""

from __future__ import annotations

import math

import torch


def psnr(
    pred: torch.Tensor,  # [H,W,3] in [0,1]
    target: torch.Tensor,  # [H,W,3] in [0,1]
    mask: torch.Tensor | None = None,  # [H,W] bool; None = all pixels
) -> float:
    """Peak signal-to-noise ratio [dB] for peak 1.0 (``inf`` for identical images)."""
    se = (pred.detach().clamp(0, 1) - target).double().pow(2).mean(-1)
    mse = float(se[mask].mean()) if mask is not None else float(se.mean())
    return math.inf if mse == 0 else -10.0 * math.log10(mse)


def depth_abs_errors(
    pred: torch.Tensor,  # [H,W] [m]
    target: torch.Tensor,  # [H,W] [m], 0 = invalid
) -> torch.Tensor:  # [M] [m]
    """|pred - target| on every pixel with valid (positive, finite) target depth."""
    valid = torch.isfinite(target) & (target > 0)
    return (pred.detach() - target)[valid].abs()
