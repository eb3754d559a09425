"""The benchmarks' statistics, tables and plots (app.bench_report)."""

from __future__ import annotations

import math

import pytest

from app import bench_report as rep


def test_wilson_interval_contains_the_rate_and_stays_in_bounds() -> None:
    for k, n in [(0, 5), (5, 5), (3, 10), (81, 100)]:
        lo, hi = rep.wilson_interval(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
        assert hi - lo > 0  # never a point, even at 0/n and n/n
    # Known value (Wilson 1927; e.g. statsmodels proportion_confint(8, 10, method="wilson")).
    lo, hi = rep.wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    assert rep.wilson_interval(0, 0) == (0.0, 1.0)
    # More trials at the same rate give a narrower interval.
    a, b = rep.wilson_interval(8, 10), rep.wilson_interval(80, 100)
    assert b[1] - b[0] < a[1] - a[0]
    with pytest.raises(ValueError, match="successes"):
        rep.wilson_interval(6, 5)


def test_rate_and_its_text() -> None:
    r = rep.rate(17, 20)
    assert r["rate"] == 0.85 and r["trials"] == 20 and r["successes"] == 17
    assert rep.fmt_rate(r).startswith("85.0 % (17/20")
    assert rep.rate(0, 0)["rate"] is None and "0 trials" in rep.fmt_rate(rep.rate(0, 0))


def test_spread_median_and_percentiles() -> None:
    s = rep.spread([5.0, 1.0, 3.0, 2.0, 4.0, float("nan"), None])
    assert s["n"] == 5 and s["median"] == 3.0 and s["min"] == 1.0 and s["max"] == 5.0
    assert s["p10"] == pytest.approx(1.4) and s["p90"] == pytest.approx(4.6)
    assert s["std"] == pytest.approx(math.sqrt(2.0))
    assert rep.spread([])["n"] == 0 and rep.spread([])["median"] is None
    assert rep.fmt_seconds(rep.spread([])) == "–"
    assert "n=5" in rep.fmt_seconds(s)


def test_markdown_table_escapes_and_checks_widths() -> None:
    t = rep.markdown_table(["a", "b"], [[1, "x|y"], ["2", "line\nbreak"]])
    lines = t.strip().splitlines()
    assert lines[0] == "| a | b |" and lines[1] == "|---|---|"
    assert lines[2] == "| 1 | x\\|y |" and lines[3] == "| 2 | line break |"
    with pytest.raises(ValueError, match="row 0 has 1 cells"):
        rep.markdown_table(["a", "b"], [[1]])


def test_plots_are_written(tmp_path) -> None:
    groups = {"object": rep.rate(9, 10), "part": rep.rate(3, 4), "empty": rep.rate(0, 0)}
    p = rep.plot_success_bars(tmp_path / "s.png", groups, "t", {"object": 0.95})
    assert p.exists() and p.read_bytes()[:4] == b"\x89PNG"
    q = rep.plot_latency_boxes(tmp_path / "l.png", {"query": [0.1, 0.2], "none": []}, "t")
    assert q.exists() and q.stat().st_size > 1000


def test_paired_bars_check_lengths(tmp_path) -> None:
    p = rep.plot_paired_bars(tmp_path / "p.png", ["a", "b"], {"x": [1, 2], "y": [2, 1]}, "t", "v")
    assert p.exists()
    with pytest.raises(ValueError, match="series 'y' has 1 values for 2 labels"):
        rep.plot_paired_bars(tmp_path / "q.png", ["a", "b"], {"x": [1, 2], "y": [2]}, "t", "v")


def test_jsonl_progress(tmp_path) -> None:
    import json

    p = rep.start_jsonl(tmp_path / "sub" / "t.jsonl")
    rep.append_jsonl(p, {"a": 1})
    rep.append_jsonl(p, {"b": 2.5})
    assert [json.loads(x) for x in p.read_text().splitlines()] == [{"a": 1}, {"b": 2.5}]
    assert rep.start_jsonl(p).read_text() == ""
