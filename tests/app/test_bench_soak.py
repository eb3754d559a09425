"""The soak's summary and table (app.benches.soak) on synthetic loops: no simulator."""

from __future__ import annotations

import math

import pytest

from app import bench_report as rep
from app.benches.soak import format_table, summarize


def _loop(i: int, query_s: float, execute_s: float, *, ok: bool = True, rss: float = 1000.0):
    verbs = [
        {"verb": "query", "s": query_s, "ok": True, "note": None},
        {"verb": "execute_grasp", "s": execute_s, "ok": ok, "note": None if ok else "dropped"},
    ]
    return {
        "loop": i,
        "ok": ok,
        "failed_verb": None if ok else "execute_grasp",
        "error": None if ok else "dropped",
        "verbs": verbs,
        "rss_mib": rss,
    }


def test_the_summary_counts_loops_and_takes_p95_per_verb_and_memory_growth() -> None:
    # 20 queries of 0.1 .. 2.0 s: p95 interpolates between the 19th and 20th (1.9, 2.0).
    loops = [_loop(i, 0.1 * (i + 1), 5.0, ok=i != 7, rss=1010.0 + i) for i in range(20)]
    s = summarize(loops, {"rss_mib": 1000.0, "os_threads": 40, "python_threads": 9},
                  {"rss_mib": 1060.0, "os_threads": 41, "python_threads": 9})  # fmt: skip
    assert (s["loops"], s["loops_ok"]) == (20, 19)
    assert s["failures_by_verb"] == {"execute_grasp": 1}
    q = s["latency"]["query"]
    assert (q["n"], q["failed"]) == (20, 0)
    # position 0.95 * 19 = 18.05: 1.9 + 0.05 * (2.0 - 1.9)
    assert q["p95_s"] == pytest.approx(1.905, abs=1e-9)
    assert q["p95_s"] == pytest.approx(rep.percentile([0.1 * (i + 1) for i in range(20)], 0.95))
    assert q["median_s"] == pytest.approx(1.05) and q["max_s"] == pytest.approx(2.0)
    assert s["latency"]["execute_grasp"]["failed"] == 1
    assert s["rss_growth"] == pytest.approx(0.06)  # 1000 -> 1060 MiB
    assert s["rss_growth_within_target"] is False
    assert s["rss_growth_after_loop_1"] == pytest.approx(50 / 1010, abs=1e-4)
    assert s["os_threads"] == {"start": 40, "end": 41}
    table = format_table(s)
    assert "loops: 19/20 passed (failed at: 1 execute_grasp)" in table
    assert "1000.0 -> 1060.0 MiB (+6.0 %; NOT within the 5 % target)" in table
    assert "threads: OS 40 -> 41" in table
    assert "| query | 20 | 0 | 1.050 | 1.905 | 2.000 |" in table


def test_percentile_interpolates_and_refuses_a_bad_fraction() -> None:
    assert rep.percentile([3.0, 1.0, 2.0], 0.5) == 2.0
    assert rep.percentile([1.0, 2.0], 0.95) == pytest.approx(1.95)
    assert math.isnan(rep.percentile([], 0.5))
    with pytest.raises(ValueError, match="fraction must lie in"):
        rep.percentile([1.0], 95)
