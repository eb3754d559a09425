"""The threshold sliders' histograms: a query's scores over the Gaussians, with the
threshold marked and what it keeps, as a small SVG for the page (``gui.add_html``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from splat.query import above_threshold

KEPT_COLOR = "#1f8ef1"  # bars the threshold keeps
DROPPED_COLOR = "#b8c2cc"  # bars below it
LINE_COLOR = "#e8590c"  # the threshold


def histogram_svg(
    counts: Sequence[int],  # [B] Gaussians per score bin over [0, 1]
    threshold: float,
    *,
    width_px: int = 260,
    height_px: int = 56,
) -> str:
    """Bars of ``counts`` (heights by square root, so a few high scorers still show beside
    thousands of low ones), those above ``threshold`` coloured, and a line at it."""
    n = len(counts)
    if n == 0:
        return "<p>no scores yet: run a query</p>"
    top = max(1, max(counts))
    bw = width_px / n
    k0 = round(threshold * n)  # the first bin the threshold keeps
    bars = []
    for k, c in enumerate(counts):
        if c <= 0:
            continue
        h = max(1.0, (height_px - 2) * math.sqrt(c / top))
        color = KEPT_COLOR if k >= k0 else DROPPED_COLOR
        bars.append(
            f'<rect x="{k * bw:.2f}" y="{height_px - h:.2f}" width="{max(bw - 0.3, 0.5):.2f}" '
            f'height="{h:.2f}" fill="{color}"><title>{k / n:.2f}–{(k + 1) / n:.2f}: {c}'
            "</title></rect>"
        )
    x = min(max(threshold, 0.0), 1.0) * width_px
    kept, total = above_threshold(counts, threshold), int(sum(counts))
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width_px}" height="{height_px}" '
        f'data-kept="{kept}" data-total="{total}">'
        + "".join(bars)
        + f'<line x1="{x:.2f}" y1="0" x2="{x:.2f}" y2="{height_px}" stroke="{LINE_COLOR}" '
        'stroke-width="2"/></svg>'
        + f"<p>τ = {threshold:.2f} keeps {kept} of the {total} Gaussians that resemble the "
        "word (before clustering)</p>"
    )
