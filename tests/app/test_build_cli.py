"""``graspsplats build``: the ``--features`` flag, and a bad ``--out`` refused before any work
(the command end to end: tests/app/test_build.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from app.cli import main
from robot_io.dataset import save_dataset
from tests.splat.test_distill import frames


@pytest.mark.slow
def test_cli_build_features_flag(tmp_path, capsys) -> None:
    path = tmp_path / "data"
    save_dataset(frames(4), path)
    tiny = ["--iterations", "4", "--max-gaussians", "150", "--train-width", "24", "--quiet"]
    assert (
        main(["build", str(path), "--out", str(tmp_path / "none"), "--features", "none", *tiny])
        == 0
    )
    rep = json.loads((tmp_path / "none" / "report.json").read_text())
    assert rep["features"] is None and rep["seconds"]["features"] == 0.0
    assert main(["build", str(path), "--out", str(tmp_path / "sim"), *tiny]) == 0  # labels: sim
    rep = json.loads((tmp_path / "sim" / "report.json").read_text())
    assert rep["features"]["name"].startswith("sim-labels") and rep["seconds"]["features"] > 0
    assert any((path / ".graspsplats-features").glob("*.npz"))  # cached next to the data
    assert "sim-labels" in capsys.readouterr().err


def test_cli_refuses_bad_out_before_any_work(tmp_path: Path, monkeypatch, capsys) -> None:
    import app.commands.build as cmd
    import splat.build

    def boom(*a, **k):
        raise AssertionError("work started before --out was checked")

    monkeypatch.setattr(splat.build, "build_scene", boom)
    monkeypatch.setattr(cmd, "load_dataset_args", boom)
    from app.cli import main

    (tmp_path / "f.txt").write_text("x")
    rc = main(["build", str(tmp_path / "no-data"), "--out", str(tmp_path / "f.txt" / "s")])
    assert rc == 1
    err = capsys.readouterr().err
    assert "--out" in err and "which is a file" in err and "AssertionError" not in err
