"""The build report as the product reads it: ``graspsplats grasp`` its cameras, the grasp
bench its data set; a missing or malformed report is an error naming the file."""

from __future__ import annotations

from pathlib import Path

from splat.build import read_build_report
from tests.splat.test_scene_files import _raises_naming


def test_report_readers_in_the_product(tmp_path: Path) -> None:
    from app.benches.grasp import _scene_dataset
    from app.commands.grasp import _scene_cameras

    report = tmp_path / "report.json"
    _raises_naming(FileNotFoundError, report, "no such file", read_build_report, tmp_path)
    assert _scene_cameras(tmp_path) is None  # no report: no cameras, no error
    report.write_text("[1]")
    _raises_naming(ValueError, report, "JSON object", _scene_cameras, tmp_path)
    _raises_naming(ValueError, report, "JSON object", _scene_dataset, tmp_path)
    report.write_text("{}")
    _raises_naming(ValueError, report, "no 'dataset' field", _scene_dataset, tmp_path)
