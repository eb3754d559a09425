"""``graspsplats bench tasks --quick --seeds 1``: the task bench runs end to end on franky-sim
(a small scan and build) and its JSON carries every row with its n, rate and Wilson interval,
the scene-follows figures and the place planning times, and names its feature source."""

from __future__ import annotations

import json

import pytest


@pytest.mark.sim
@pytest.mark.slow
def test_quick_task_bench_writes_every_row_with_n_rate_and_interval(tmp_path):
    from app.cli import main

    out = tmp_path / "tasks.json"
    args = ["bench", "tasks", "--quick", "--seeds", "1", "--scan-frames", "4"]
    args += ["--iterations", "40", "--json", str(out), "--report", str(tmp_path)]
    assert main([*args, "--scenes", str(tmp_path / "scenes")]) == 0
    data = json.loads(out.read_text())
    assert data["feature_source"].startswith("sim-labels (simulator ground truth")
    assert data["seeds"] == [10] and 10 not in data["tuned_on"]
    assert set(data["rows"]) == {"place_at", "drawer"}
    for name, row in data["rows"].items():
        assert row["trials"] == 1, (name, row)
        assert row["rate"] in (0.0, 1.0) and row["successes"] == row["rate"]
        lo, hi = row["ci95"]
        assert 0.0 <= lo <= row["rate"] <= hi <= 1.0
    trials = {t["row"]: t for t in data["trials"]}
    for t in trials.values():  # a failed trial says where and why
        assert t["success"] or (t["stage"] and t["reason"]), t
    for key in ("follow_centroid", "follow_iou"):
        assert {"trials", "rate", "ci95"} <= set(data[key])
    if trials["place_at"]["stage"] not in ("query", "grasp", "plan"):  # a place was planned
        assert data["plan_place_s"]["n"] == 1 and data["plan_place_s"]["median"] > 0
    assert "| pick-and-place to a clicked point" in (tmp_path / "tasks.md").read_text()
