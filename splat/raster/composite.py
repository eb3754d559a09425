"""Front-to-back alpha compositing over pixel-sorted pairs, with a hand-written backward.

Autograd over the per-pair graph would save a dozen [M] tensors and run ~3x the ops; the
backward here is the 3DGS one (each alpha's gradient needs what is composited behind it,
a segmented suffix sum) written as vectorised tensor ops. Channel sums go through CSR
sparse x dense products, which beat per-pair gathers of [M, C] by an order of magnitude
on CPU.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import Tensor

from splat.raster.config import RasterConfig
from splat.raster.pairs import Pairs, exclusive_segment_sum


def _csr(crow: Tensor, col: Tensor, values: Tensor, shape: tuple[int, int]) -> Tensor:
    with warnings.catch_warnings():
        # "Sparse CSR tensor support is in beta" is for library authors, not our callers.
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, values, shape, check_invariants=False)


class _Composite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, params, colors, background, pairs, n_pix, config):
        # params [V, 6] (mx, my, a, b, c, opacity); colors [V, C]; background [C] or None
        # Row-per-parameter layout: every per-pair op then runs on contiguous memory.
        mx, my, a, b, c, o = params.T.contiguous().index_select(1, pairs.rank)  # 6 x [M]
        dx = pairs.px - mx
        dy = pairs.py - my
        sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
        g = torch.exp(-sigma)
        raw = o * g
        alpha = raw.clamp(max=config.max_alpha)
        # gsplat skips a pair below the alpha threshold (or with sigma < 0, i.e. a broken
        # conic) and stops a pixel before the pair that takes T to the cut-off.
        hit = (alpha >= config.alpha_threshold) & (sigma >= 0)
        alpha = torch.where(hit, alpha, torch.zeros_like(alpha))
        log1m = torch.log1p(-alpha)
        log_before, _ = exclusive_segment_sum(log1m, pairs.pix, pairs.pix_crow)
        cutoff = config.transmittance_cutoff
        if cutoff > 0:
            hit &= (log_before + log1m) > math.log(cutoff)
            alpha = torch.where(hit, alpha, torch.zeros_like(alpha))
        T = torch.exp(log_before).to(alpha.dtype)
        w = alpha * T
        V = params.shape[0]
        ones = torch.ones_like(colors[:, :1])
        W = _csr(pairs.pix_crow, pairs.rank, w, (n_pix, V))
        out = W @ torch.cat([colors, ones], dim=-1)  # [P, C + 1]
        out, acc = out[:, :-1], out[:, -1]
        T_final = 1.0 - acc
        if background is not None:
            out = out + T_final[:, None] * background
        # Where a pair hit unclamped, alpha = o exp(-sigma) exactly: backward needs no raw.
        unclamped = hit & (raw <= config.max_alpha)
        ctx.save_for_backward(
            params, colors, background, dx, dy, g, alpha, T, w, T_final, unclamped
        )
        ctx.pairs = pairs
        ctx.n_pix = n_pix
        return out, acc

    @staticmethod
    def backward(ctx, g_out, g_acc):
        params, colors, background, dx, dy, g, alpha, T, w, T_final, unclamped = ctx.saved_tensors
        pairs: Pairs = ctx.pairs
        V, n_pix = params.shape[0], ctx.n_pix
        g_out = g_out.contiguous()
        # acc = sum(w) = 1 - T_final, and the background is weighted by T_final.
        g_sum = g_acc if background is None else g_acc - g_out @ background  # [P]
        # dL/dw_i = <dL/dout_p, colour_i> + dL/dsum_p for pair i at pixel p.
        q = (
            g_out.T.contiguous().index_select(1, pairs.pix)
            * colors.T.contiguous().index_select(1, pairs.rank)
        ).sum(0) + g_sum.index_select(0, pairs.pix)
        # w_j for j behind i depends on alpha_i through T_j: the suffix sum of q w.
        qw = q * w
        qw_before, qw_total = exclusive_segment_sum(qw, pairs.pix, pairs.pix_crow)
        behind = (qw_total.index_select(0, pairs.pix) - qw_before).to(w.dtype) - qw
        g_alpha = q * T - behind / (1.0 - alpha)
        g_alpha = torch.where(unclamped, g_alpha, torch.zeros_like(g_alpha))
        g_sigma = -g_alpha * alpha  # alpha = o exp(-sigma) where unclamped
        # The conic is constant per Gaussian, so sum the pair terms first and apply it after:
        # dsigma/dmean = -(conic @ d), dsigma/dconic = (dx²/2, dx dy, dy²/2).
        sdx = g_sigma * dx
        sdy = g_sigma * dy
        per_pair = torch.stack(
            [sdx, sdy, 0.5 * sdx * dx, sdx * dy, 0.5 * sdy * dy, g_alpha * g], dim=0
        )  # [6, M]
        sums = torch.zeros(6, V, dtype=w.dtype, device=w.device)
        sums.index_add_(1, pairs.rank, per_pair)
        a, b, c = params[:, 2], params[:, 3], params[:, 4]
        g_params = torch.stack(
            [
                -(a * sums[0] + b * sums[1]),
                -(b * sums[0] + c * sums[1]),
                sums[2],
                sums[3],
                sums[4],
                sums[5],
            ],
            dim=-1,
        )
        g_colors = None
        if ctx.needs_input_grad[1]:
            by_rank = pairs.by_rank
            Wt = _csr(
                pairs.rank_crow,
                pairs.pix_by_rank,
                w.index_select(0, by_rank),
                (V, n_pix),
            )
            g_colors = Wt @ g_out
        g_bg = None
        if background is not None and ctx.needs_input_grad[2]:
            g_bg = T_final @ g_out
        return g_params, g_colors, g_bg, None, None, None


def composite(
    params: Tensor,  # [V, 6] (mx, my, conic a, b, c, opacity), ranked front to back
    colors: Tensor,  # [V, C]
    background: Tensor | None,  # [C]
    pairs: Pairs,
    n_pix: int,
    config: RasterConfig,
) -> tuple[Tensor, Tensor]:  # [P, C] composited channels, [P] alpha
    """Differentiable in ``params``, ``colors`` and ``background``."""
    return _Composite.apply(params, colors, background, pairs, n_pix, config)
