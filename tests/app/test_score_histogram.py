"""The threshold slider's histogram: bars by score, those the threshold keeps coloured,
the line at the threshold, and the count it keeps."""

from __future__ import annotations

import re

from app.score_histogram import DROPPED_COLOR, KEPT_COLOR, histogram_svg


def test_the_bars_above_the_threshold_are_the_kept_ones_and_the_count_adds_up():
    counts = [0] * 100
    counts[10], counts[55], counts[70], counts[99] = 500, 7, 3, 2
    svg = histogram_svg(counts, 0.6, width_px=200)
    bars = re.findall(r'<rect x="([\d.]+)"[^>]*fill="(#\w+)"', svg)
    assert len(bars) == 4  # empty bins draw nothing
    assert [c for _, c in bars] == [DROPPED_COLOR, DROPPED_COLOR, KEPT_COLOR, KEPT_COLOR]
    assert 'x1="120.00"' in svg  # the line at 0.6 of 200 px
    assert 'data-kept="5"' in svg and 'data-total="512"' in svg
    assert "τ = 0.60 keeps 5 of the 512 Gaussians" in svg
    # The slider moved down: the 7 at 0.55 are kept too.
    assert 'data-kept="12"' in histogram_svg(counts, 0.55)
    assert "run a query" in histogram_svg([], 0.5)
