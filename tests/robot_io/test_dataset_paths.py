"""Image paths in ``dataset.json``: confined to the folder, one file per frame."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from robot_io.dataset import load_dataset, save_dataset
from robot_io.validate import DatasetError
from tests.robot_io.test_dataset import make_frames


@pytest.fixture
def good_set(tmp_path: Path) -> Path:
    return save_dataset(make_frames(3), tmp_path / "set")


def _edit_frame(root: Path, i: int, **changes: object) -> None:
    p = root / "dataset.json"
    index = json.loads(p.read_text())
    index["frames"][i].update(changes)
    p.write_text(json.dumps(index))


def _outside_copy(root: Path, rel: str) -> Path:
    """A copy of ``root/rel`` beside the folder (outside it)."""
    out = root.parent / f"outside-{Path(rel).name}"
    shutil.copy(root / rel, out)
    return out


def _symlink_out(root: Path) -> None:
    out = _outside_copy(root, "rgb/000001.png")
    (root / "rgb/000001.png").unlink()
    (root / "rgb/000001.png").symlink_to(out)


# name: (corrupt(root), frame index named, words the message must hold)
BAD_PATHS: dict[str, tuple[Callable[[Path], None], int, str]] = {
    "absolute": (
        lambda r: _edit_frame(r, 1, rgb=str(r / "rgb/000001.png")),
        1,
        "is absolute",
    ),
    "climbs out": (
        lambda r: _edit_frame(r, 2, depth="../" + _outside_copy(r, "depth/000002.png").name),
        2,
        "leads outside the data set folder",
    ),
    "symlink out": (_symlink_out, 1, "leads outside the data set folder"),
    "labels out": (
        lambda r: _edit_frame(
            r,
            0,
            labels={"object": "../x.png", "part": "labels/000000_part.png"},
        ),
        0,
        "'labels.object' path '../x.png' leads outside",
    ),
    "duplicate rgb": (
        lambda r: _edit_frame(r, 2, rgb="rgb/000000.png"),
        2,
        "is the same file as frame 0's 'rgb'",
    ),
    "duplicate depth spelled differently": (
        lambda r: _edit_frame(r, 1, depth="./depth/../depth/000000.png"),
        1,
        "is the same file as frame 0's 'depth'",
    ),
    "depth is another frame's colour": (
        lambda r: _edit_frame(r, 1, depth="rgb/000000.png"),
        1,
        "is the same file as frame 0's 'rgb'",
    ),
    "path not a string": (lambda r: _edit_frame(r, 0, rgb=7), 0, "expected a file path"),
    "empty path": (lambda r: _edit_frame(r, 2, depth=""), 2, "expected a file path"),
}


@pytest.mark.parametrize("name", sorted(BAD_PATHS))
def test_bad_frame_path_is_refused(good_set: Path, name: str) -> None:
    corrupt, frame, problem = BAD_PATHS[name]
    corrupt(good_set)
    with pytest.raises(DatasetError) as info:
        load_dataset(good_set)
    msg = str(info.value)
    assert f"dataset.json frame {frame}:" in msg and problem in msg, msg


def test_outside_paths_load_only_when_allowed(good_set: Path) -> None:
    out = _outside_copy(good_set, "rgb/000001.png")
    _edit_frame(good_set, 1, rgb=str(out))
    with pytest.raises(DatasetError, match="is absolute"):
        load_dataset(good_set)
    loaded = load_dataset(good_set, allow_outside=True)
    assert np.array_equal(loaded[1].rgb, make_frames(3)[1].rgb)


def test_a_dotdot_that_stays_inside_is_fine(good_set: Path) -> None:
    _edit_frame(good_set, 0, rgb="depth/../rgb/000000.png")
    assert len(load_dataset(good_set)) == 3


def test_duplicates_among_frames_not_picked_are_not_read(good_set: Path) -> None:
    _edit_frame(good_set, 1, rgb="rgb/000000.png")
    assert len(load_dataset(good_set, stride=2)) == 2  # frames 0 and 2: no duplicate
