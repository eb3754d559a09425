"""``graspsplats log`` on a run folder, its log, and bad input (one line naming the input,
exit 1, no traceback); ``graspsplats serve`` writes its log in a new folder of its own
under --runs-dir and prints its path."""

from __future__ import annotations

import json

import pytest

from app.cli import build_parser, main
from app.commands.serve import run_app
from app.history import HISTORY_NAME, HistoryLog, new_run_folder
from tests.app.test_engine import FakeSource


@pytest.fixture
def run(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    with HistoryLog(folder / HISTORY_NAME) as log:
        log.record("scan", "done", reason="scanned 4 frames")
        log.record(
            "execute", "done", what="approval", reason="approved pick the mug", plan_hash="ab" * 32
        )
        log.record("scan", "refused", role="viewer", reason="only the operator may do this")
    return folder


def test_log_prints_the_run_as_a_table_or_as_json(run, capsys) -> None:
    assert main(["log", str(run)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split() == ["time", "role", "what", "result", "plan", "reason"]
    assert len(out) == 4 and "ab" * 6 in out[2] and out[2].endswith("approved pick the mug")
    assert out[3].split()[2:5] == ["viewer", "scan", "refused"]
    assert main(["log", str(run / HISTORY_NAME), "--json", "--last", "2"]) == 0
    lines = [json.loads(s) for s in capsys.readouterr().out.splitlines()]
    assert [(e["what"], e["role"]) for e in lines] == [("approval", "operator"), ("scan", "viewer")]


@pytest.mark.parametrize(
    ("name", "words"),
    [
        ("missing", "no such folder or file"),
        ("empty folder", f"no {HISTORY_NAME} in this folder"),
        ("bad line", "line 4: not JSON"),
    ],
)
def test_log_of_bad_input_is_one_line_naming_it(run, tmp_path, capsys, name, words) -> None:
    target = {"missing": tmp_path / "nowhere", "empty folder": tmp_path / "empty"}.get(name, run)
    if name == "empty folder":
        target.mkdir()
    if name == "bad line":
        with (run / HISTORY_NAME).open("a") as f:
            f.write('{"time": "cut off\n')
    assert main(["log", str(target)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("graspsplats log: error: "), err
    assert str(target) in err[0] and words in err[0], err


def test_each_run_gets_a_new_folder_of_its_own(tmp_path) -> None:
    root = tmp_path / "runs"
    first = new_run_folder(root, now=0.0)
    (first / "kept").write_text("x")
    second = new_run_folder(root, now=0.0)  # the same second: a new folder beside it
    assert second.name == first.name + "-2" and (first / "kept").read_text() == "x"
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="not a folder"):
        new_run_folder(tmp_path / "file")


def test_serve_keeps_its_history_in_its_run_folder(tmp_path, capsys) -> None:
    runs = tmp_path / "runs"
    fast = ["--exit-after", "0", "--no-browser-hint"]
    args = build_parser().parse_args(
        ["serve", "--port", "0", "--no-passcode", "--runs-dir", str(runs), *fast]
    )
    assert run_app(args, FakeSource, auto=False) == 0
    (folder,) = runs.iterdir()
    out = capsys.readouterr().out.splitlines()
    assert f"history: {folder / HISTORY_NAME}" in out
    assert (folder / HISTORY_NAME).read_text() == ""  # nothing was done: nothing logged
