"""Which (pixel, Gaussian) pairs a frame needs, in compositing order (no gradients).

On a CPU the cost of splatting is the number of (pixel, Gaussian) evaluations, so the torch
backend bins at pixel granularity instead of in 16x16 tiles (which evaluate ~10x more
pairs at 160x120 for the same image). Each Gaussian enumerates, row by row, exactly the
pixels inside the ellipse where its alpha can reach the threshold (solved in closed form
per row, widened by a hair; the compositor re-applies the exact test). Gaussians are
enumerated front to back, so one stable sort by pixel id leaves each pixel's run in depth
order.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from splat.raster.config import RasterConfig
from splat.raster.project import Projected

_MARGIN_PX = 1e-3
"""Intervals are widened by this so rounding never drops a pixel the exact test keeps."""


@dataclass(frozen=True)
class Pairs:
    """Candidate pairs, pixel-major and front to back within a pixel."""

    order: Tensor  # [V] ids of visible Gaussians, front to back; a "rank" r indexes it
    rank: Tensor  # [M] int64 rank of each pair's Gaussian
    pix: Tensor  # [M] int64 pixel id y * W + x
    px: Tensor  # [M] pixel-centre x (float)
    py: Tensor  # [M] pixel-centre y (float)
    pix_crow: Tensor  # [P + 1] CSR row offsets of pixels into the pair list
    by_rank: Tensor  # [M] pair indices regrouped by rank (front to back)
    pix_by_rank: Tensor  # [M] ``pix[by_rank]``
    rank_crow: Tensor  # [V + 1] CSR row offsets of ranks into ``by_rank``


def _offsets(
    counts: Tensor,  # [S] int64
) -> Tensor:  # [S + 1]
    return torch.cat([counts.new_zeros(1), torch.cumsum(counts, 0)])


def _expand(
    counts: Tensor,  # [S] int64 items per segment
) -> tuple[Tensor, Tensor, Tensor]:  # [T] segment of each item, [T] index within it, [S+1]
    offsets = _offsets(counts)
    seg = torch.repeat_interleave(torch.arange(counts.numel(), device=counts.device), counts)
    local = torch.arange(seg.numel(), device=counts.device) - offsets.index_select(0, seg)
    return seg, local, offsets


@torch.no_grad()
def build_pairs(
    proj: Projected,
    opacities: Tensor,  # [N]
    width: int,
    height: int,
    config: RasterConfig,
) -> Pairs:
    dtype = proj.means2d.dtype
    visible = (proj.radii[:, 0] > 0).nonzero().squeeze(-1)
    order = visible[torch.argsort(proj.depths[visible], stable=True)]
    mx, my = proj.means2d[order].unbind(-1)
    a, b, c = proj.conics[order].unbind(-1)
    rx, ry = proj.radii[order].to(dtype).unbind(-1)
    # alpha = o exp(-sigma) >= thr  <=>  sigma <= ln(o / thr): an ellipse.
    s_max = torch.log(opacities[order] / config.alpha_threshold).clamp(min=0)
    det = (a * c - b * b).clamp(min=1e-20)
    ey = torch.sqrt(2.0 * s_max * a / det) + _MARGIN_PX
    ey = torch.minimum(ey, ry)  # the screen radius may be clamped (max_radius_px)
    y0 = torch.ceil(my - ey - 0.5).clamp(min=0)
    y1 = torch.floor(my + ey - 0.5).clamp(max=height - 1)
    n_rows = (y1 - y0 + 1).clamp(min=0).long()

    seg_rank, row_local, _ = _expand(n_rows)
    iy = y0.index_select(0, seg_rank) + row_local.to(dtype)
    g = lambda t: t.index_select(0, seg_rank)  # noqa: E731
    a_s, b_s, mx_s, rx_s = g(a), g(b), g(mx), g(rx)
    dy = iy + 0.5 - g(my)
    # Per row, the x-interval of the ellipse: roots of a dx² + 2 b dy dx + c dy² = 2 s_max.
    half = torch.sqrt((2.0 * a_s * g(s_max) - g(det) * dy * dy).clamp(min=0)) / a_s
    centre = mx_s - b_s * dy / a_s
    lo = torch.maximum(centre - half - _MARGIN_PX, mx_s - rx_s)
    hi = torch.minimum(centre + half + _MARGIN_PX, mx_s + rx_s)
    x0 = torch.ceil(lo - 0.5).clamp(min=0)
    x1 = torch.floor(hi - 0.5).clamp(max=width - 1)
    n_cols = (x1 - x0 + 1).clamp(min=0).long()

    pair_seg, col_local, col_offsets = _expand(n_cols)
    row_start = (iy * width + x0).long()
    pix = row_start.index_select(0, pair_seg) + col_local
    rank_gen = seg_rank.index_select(0, pair_seg)

    # Stable: pairs were generated front to back, so each pixel's run stays front to back.
    # A 16-bit key sorts ~2x faster on CPU (fewer radix passes) whenever it fits.
    key_dtype = torch.int16 if width * height <= 32767 else torch.int32
    perm = torch.argsort(pix.to(key_dtype), stable=True)
    pix_by_rank = pix
    pix = pix.index_select(0, perm)
    rank = rank_gen.index_select(0, perm)
    by_rank = torch.empty_like(perm)
    by_rank[perm] = torch.arange(perm.numel(), device=perm.device)
    # Rank r's pairs start where its first row's pixels start in generation order.
    row_offsets = _offsets(n_rows)
    rank_crow = col_offsets.index_select(0, row_offsets)

    pixf = pix.to(dtype)
    py = torch.floor((pixf + 0.5) / width)
    px = pixf - py * width + 0.5
    pix_crow = _offsets(torch.bincount(pix, minlength=width * height))
    return Pairs(
        order=order,
        rank=rank,
        pix=pix,
        px=px,
        py=py + 0.5,
        pix_crow=pix_crow,
        by_rank=by_rank,
        pix_by_rank=pix_by_rank,
        rank_crow=rank_crow,
    )


def exclusive_segment_sum(
    x: Tensor,  # [M] per-pair values, pixel-major
    seg: Tensor,  # [M] segment id of each pair
    crow: Tensor,  # [S + 1]
) -> tuple[Tensor, Tensor]:  # [M] float64 sum of earlier x in the segment, [S] totals
    """Segmented prefix sums via one global cumsum in float64 (float32 would lose a
    pixel's sum against a running total of ~10⁵)."""
    cs = torch.empty(x.numel() + 1, dtype=torch.float64, device=x.device)
    cs[0] = 0.0
    torch.cumsum(x, 0, dtype=torch.float64, out=cs[1:])
    base = cs.index_select(0, crow)
    before = cs[:-1] - base[:-1].index_select(0, seg)
    totals = base[1:] - base[:-1]
    return before, totals
