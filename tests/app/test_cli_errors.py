"""``graspsplats`` errors: one line naming the input, exit 1; the traceback only with --debug."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import app.commands.grasp as grasp_cmd
from app.cli import main
from grasp.cloud import write_ply


@pytest.fixture
def cloud(tmp_path: Path) -> Path:
    return write_ply(tmp_path / "c.ply", np.zeros((3, 3)))


def _raiser(exc: BaseException):
    def load_target(args):
        raise exc

    return load_target


# name: (exception the command raises, words the one line must hold; "{p}" is the cloud)
ERRORS = {
    "permission": (lambda p: PermissionError(13, "Permission denied", str(p)), "Permission denied"),
    "is a folder": (lambda p: IsADirectoryError(21, "Is a directory", str(p)), "Is a directory"),
    "not a folder": (
        lambda p: NotADirectoryError(20, "Not a directory", str(p / "x")),
        "Not a directory",
    ),
    "json": (lambda p: json.JSONDecodeError("Expecting value", "{oops", 1), "invalid JSON"),
    "unicode": (
        lambda p: UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"),
        "not utf-8 text",
    ),
    "key": (lambda p: KeyError("frames"), "KeyError: 'frames'"),
    "type": (lambda p: TypeError("'NoneType' object is not subscriptable"), "TypeError: "),
    "index": (lambda p: IndexError("list index out of range"), "IndexError: list index"),
    "os without file": (lambda p: OSError(28, "No space left on device"), "OSError: "),
    "multi-line value": (lambda p: ValueError(f"{p}: first\nsecond"), "first second"),
}
UNEXPECTED = {"key", "type", "index", "os without file"}


@pytest.mark.parametrize("name", sorted(ERRORS))
def test_error_is_one_line_naming_the_input(
    cloud: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, name: str
) -> None:
    make, words = ERRORS[name]
    monkeypatch.setattr(grasp_cmd, "load_target", _raiser(make(cloud)))
    assert main(["grasp", str(cloud)]) == 1
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("graspsplats grasp: error: "), err
    assert str(cloud) in lines[0] and words in lines[0], err
    assert "Traceback" not in err
    assert ("run with --debug for the traceback" in lines[0]) == (name in UNEXPECTED), err


@pytest.mark.parametrize("name", ["key", "permission"])
def test_debug_prints_the_traceback(
    cloud: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture, name: str
) -> None:
    monkeypatch.setattr(grasp_cmd, "load_target", _raiser(ERRORS[name][0](cloud)))
    assert main(["--debug", "grasp", str(cloud)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):"), err
    assert err.strip().splitlines()[-1].startswith("graspsplats grasp: error: "), err


def test_debug_prints_the_traceback_of_a_library_error(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    bad = tmp_path / "c.pcd"
    bad.write_text("not a cloud\n")
    assert main(["grasp", str(bad)]) == 1
    assert "Traceback" not in capsys.readouterr().err
    assert main(["--debug", "grasp", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "not a PCD point cloud" in err.strip().splitlines()[-1]


def test_interrupt_is_130(
    cloud: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    monkeypatch.setattr(grasp_cmd, "load_target", _raiser(KeyboardInterrupt()))
    assert main(["grasp", str(cloud)]) == 130
    assert capsys.readouterr().err.strip() == "interrupted"


@pytest.mark.parametrize(
    "rel, words",
    [("c.ply/inside.pcd", "no point cloud at"), ("nothing.pcd", "no point cloud at")],
)
def test_unreadable_cloud_path_is_one_line(
    cloud: Path, capsys: pytest.CaptureFixture, rel: str, words: str
) -> None:
    path = cloud.parent / rel
    assert main(["grasp", str(path)]) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and str(path) in err and words in err, err


# Numeric options of other commands: refused by the parser, naming the option.
BAD_OPTIONS = [
    (["query", "s", "--threshold", "1.5"], "--threshold"),
    (["query", "s", "--temperature", "nan"], "--temperature"),
    (["query", "s", "--min-similarity", "-2"], "--min-similarity"),
    (["capture", "--out", "o", "--depth-noise", "-0.1"], "--depth-noise"),
    (["capture", "--out", "o", "--seed", "-3"], "--seed"),
    (["track", "s", "--seed", "0", "--target", "mug", "--duration", "nan"], "--duration"),
    (["track", "s", "--seed", "0", "--target", "mug", "--rate", "inf"], "--rate"),
    (["track", "s", "--seed", "0", "--target", "mug", "--threads", "0"], "--threads"),
    (["track", "s", "--seed", "0", "--target", "mug", "--rest", "-1"], "--rest"),
    (["execute", "s", "--object", "mug", "--lift", "nan"], "--lift"),
    (["execute", "s", "--object", "mug", "--rank", "-1"], "--rank"),
    (["execute", "s", "--object", "mug", "--iterations", "0"], "--iterations"),
    (["dataset", "info", "d", "--stride", "0"], "--stride"),
    (["dataset", "info", "d", "--max-frames", "-2"], "--max-frames"),
    (["dataset", "info", "d", "--depth-trunc", "nan"], "--depth-trunc"),
]


@pytest.mark.parametrize("argv, option", BAD_OPTIONS, ids=[" ".join(a) for a, _ in BAD_OPTIONS])
def test_bad_numeric_option_is_refused(
    capsys: pytest.CaptureFixture, argv: list[str], option: str
) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"argument {option}: must be" in last, last
