"""``graspsplats bench real``: the real-data section of the benchmarks (7-Scenes build, grasps
on the real clouds), run in its quick mode on the shared data, and with that data absent."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from app.benches.build import SEVEN_SCENES, shared_data_root
from app.cli import main

CLOUDS = ("gpd_table_mug", "graspnet_example")


def _run_quick(report: Path) -> dict:
    assert main(["bench", "real", "--quick", "--report", str(report)]) == 0
    return json.loads((report / "real.json").read_text())


@pytest.mark.slow
def test_quick_run_writes_the_report_with_computed_figures(tmp_path, capsys) -> None:
    root = shared_data_root()
    if not root.is_dir():
        pytest.skip(f"real data absent: {root}")
    out = _run_quick(tmp_path)
    assert out["benchmark"] == "real" and out["settings"]["quick"]
    assert out["settings"]["repeats"] == 1
    md = (tmp_path / "real.md").read_text()
    assert md.startswith("# Real data") and "## Reconstruction" in md and "## Grasps" in md
    assert (tmp_path / "real.png").read_bytes()[:4] == b"\x89PNG"
    seven = out["reconstruction"]["rows"][0]
    if (root / SEVEN_SCENES).is_dir():
        assert seven["status"] == "ok"
        assert math.isfinite(seven["psnr_db"]) and seven["psnr_db"] > 5.0
        assert math.isfinite(seven["depth_median_abs_mm"]) and seven["depth_median_abs_mm"] > 0
        assert seven["gaussians"] > 0 and seven["iterations"] == 150  # the quick schedule
        assert seven["total_s"] > 0
        assert f"| {seven['name']} |" in md
    else:
        assert seven["status"] == "skipped" and SEVEN_SCENES in seven["reason"]
    rows = {r["data"]: r for r in out["grasps"]["rows"]}
    assert set(rows) == set(CLOUDS)
    for data, r in rows.items():
        if not (root / data).is_dir():
            assert r["status"] == "skipped" and data in r["reason"]
            continue
        assert r["status"] == "ok" and r["median_s"] > 0
        assert r["above_table_fraction"] is None or 0.0 <= r["above_table_fraction"] <= 1.0
        assert Path(r["image"]).is_file() and Path(r["image"]).parent == tmp_path
        assert f"| {r['case']} |" in md
    mug = rows["gpd_table_mug"]
    if mug["status"] == "ok":
        # The mug crop has room for grasps: none would mean the sampler broke on real data.
        assert mug["grasps"] > 0
        assert 0.0 <= mug["top10_antipodal"] <= 1.0 and mug["above_table_fraction"] == 1.0
    printed = capsys.readouterr().out
    assert "## Grasps on real clouds" in printed and "wrote" in printed


def test_absent_data_gives_skipped_rows_with_reasons(tmp_path, monkeypatch) -> None:
    missing = tmp_path / "no-shared-data"
    monkeypatch.setenv("GRASPSPLATS_SHARED_DATA", str(missing))
    report = tmp_path / "report"
    out = _run_quick(report)
    rows = out["reconstruction"]["rows"] + out["grasps"]["rows"]
    assert [r["status"] for r in rows] == ["skipped"] * 3
    assert {s["data"] for s in out["skipped"]} == {SEVEN_SCENES, *CLOUDS}
    for s in out["skipped"]:
        assert str(missing / s["data"]) in s["reason"]
    md = (report / "real.md").read_text()
    assert md.count("not measured: the data is absent") == 2
    for data in (SEVEN_SCENES, *CLOUDS):
        assert f"- {data}: data absent: {missing / data}" in md
    assert (report / "real.png").read_bytes()[:4] == b"\x89PNG"
