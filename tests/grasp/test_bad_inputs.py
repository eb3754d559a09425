"""Bad point clouds: one clear error, never a traceback (bad ``graspsplats grasp`` options:
tests/app/test_grasp_cli.py)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import grasp.cloud as cloud
from grasp.cloud import read_cloud, write_ply

PTS = np.array([[0.0, 0.1, 0.2], [1.0, 1.1, 1.2], [2.0, 2.1, 2.2]])


def _pcd_header(n: int, data: str = "ascii", points: int | None = None) -> str:
    return (
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n if points is None else points}\n"
        f"DATA {data}\n"
    )


def _ascii_rows(pts: np.ndarray) -> str:
    return "".join(f"{x} {y} {z}\n" for x, y, z in pts)


def _binary_pcd(path: Path, pts: np.ndarray, n_header: int | None = None) -> None:
    n = len(pts) if n_header is None else n_header
    path.write_bytes(_pcd_header(n, "binary").encode() + pts.astype("<f4").tobytes())


def _binary_ply(path: Path, pts: np.ndarray, n_header: int | None = None) -> None:
    n = len(pts) if n_header is None else n_header
    head = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\nproperty float x\n"
        "property float y\nproperty float z\nproperty uchar red\nend_header\n"
    )
    rec = np.zeros(len(pts), dtype=[("p", "<f4", (3,)), ("r", "u1")])
    rec["p"] = pts
    path.write_bytes(head.encode() + rec.tobytes())


# name: (file name, write(path), words the message must hold)
BAD_CLOUDS: dict[str, tuple[str, Callable[[Path], object], str]] = {
    "empty pcd": ("c.pcd", lambda p: p.write_bytes(b""), "empty file"),
    "garbage pcd": ("c.pcd", lambda p: p.write_text("hello world\n1 2 3\n"), "not a PCD"),
    "binary garbage pcd": ("c.pcd", lambda p: p.write_bytes(os.urandom(3000)), "not a PCD"),
    "pcd without data line": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(3).replace("DATA ascii\n", "")),
        "no 'DATA' line",
    ),
    "pcd points beyond its rows": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(1000) + _ascii_rows(PTS)),
        "promises 1000 points but the file holds 3",
    ),
    "pcd rows beyond its points": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(2) + _ascii_rows(PTS)),
        "extra rows",
    ),
    "pcd POINTS against WIDTH x HEIGHT": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(3, points=7) + _ascii_rows(PTS)),
        "POINTS 7 but WIDTH x HEIGHT",
    ),
    "pcd truncated binary": (
        "c.pcd",
        lambda p: _binary_pcd(p, PTS, n_header=100_000),
        "promises 100000 points",
    ),
    "pcd truncated compressed": (
        "c.pcd",
        lambda p: p.write_bytes(
            _pcd_header(3, "binary_compressed").encode()
            + np.array([500, 36], "<u4").tobytes()
            + b"\0" * 20
        ),
        "compressed block of 500 bytes is cut short",
    ),
    "pcd ragged row": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(3) + "0 0 0\n1 1\n2 2 2\n"),
        "data row 1 has 2 values",
    ),
    "pcd words for numbers": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(2) + "0 0 0\n1 one 1\n"),
        "not numbers",
    ),
    "pcd without z": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(1).replace("FIELDS x y z", "FIELDS x y w") + "0 0 0\n"),
        "lack x, y and z",
    ),
    "pcd negative width": (
        "c.pcd",
        lambda p: p.write_text(_pcd_header(1).replace("WIDTH 1", "WIDTH -4")),
        "WIDTH is '-4'",
    ),
    "one-line ply": ("c.ply", lambda p: p.write_text("ply\n"), "no 'end_header'"),
    "empty ply": ("c.ply", lambda p: p.write_bytes(b""), "empty file"),
    "ply not ply": ("c.ply", lambda p: p.write_text("solid cube\n"), "not a PLY"),
    "ply vertices beyond its rows": (
        "c.ply",
        lambda p: p.write_text(
            write_ply(p, PTS).read_text().replace("element vertex 3", "element vertex 50")
        ),
        "promises 50 points but the file holds 3",
    ),
    "ply truncated binary": (
        "c.ply",
        lambda p: _binary_ply(p, PTS, n_header=10_000),
        "promises 10000 vertices",
    ),
    "ply without vertices": (
        "c.ply",
        lambda p: p.write_text("ply\nformat ascii 1.0\nelement face 0\nend_header\n"),
        "no 'element vertex'",
    ),
    "ply unknown format": (
        "c.ply",
        lambda p: p.write_text("ply\nformat zipped 1.0\nelement vertex 0\nend_header\n"),
        "PLY format 'zipped'",
    ),
    "a folder": ("c.ply", lambda p: p.mkdir(), "is a folder"),
}


@pytest.mark.parametrize("name", sorted(BAD_CLOUDS))
def test_bad_cloud_is_one_clear_value_error(tmp_path: Path, name: str) -> None:
    fname, write, problem = BAD_CLOUDS[name]
    path = tmp_path / fname
    write(path)
    with pytest.raises(ValueError) as info:
        read_cloud(path)
    msg = str(info.value)
    assert str(path) in msg and problem in msg, msg


def test_cloud_that_is_a_fifo_is_refused_before_opening(tmp_path: Path) -> None:
    path = tmp_path / "c.pcd"
    os.mkfifo(path)  # opening it for reading would block forever
    with pytest.raises(ValueError, match="not a regular file"):
        read_cloud(path)


def test_cloud_over_the_size_bound_is_refused_before_opening(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = write_ply(tmp_path / "c.ply", PTS)
    monkeypatch.setattr(cloud, "MAX_CLOUD_BYTES", path.stat().st_size - 1)
    monkeypatch.setattr("builtins.open", lambda *a, **k: pytest.fail("opened a huge file"))
    with pytest.raises(ValueError, match="larger than"):
        read_cloud(path)


def test_missing_cloud_is_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no point cloud at"):
        read_cloud(tmp_path / "nope.pcd")


@pytest.mark.parametrize("kind", ["ascii pcd", "binary pcd", "ascii ply", "binary ply"])
def test_good_clouds_still_read(tmp_path: Path, kind: str) -> None:
    pts = np.vstack([PTS, [[np.nan, 0.0, 0.0]]])  # the non-finite point is dropped
    path = tmp_path / ("c.pcd" if "pcd" in kind else "c.ply")
    if kind == "ascii pcd":
        path.write_text(_pcd_header(4) + _ascii_rows(pts))
    elif kind == "binary pcd":
        _binary_pcd(path, pts)
    elif kind == "ascii ply":
        write_ply(path, pts)
    else:
        _binary_ply(path, pts)
    assert np.allclose(read_cloud(path), PTS, atol=1e-6)


def test_empty_but_valid_cloud_is_empty(tmp_path: Path) -> None:
    assert read_cloud(write_ply(tmp_path / "c.ply", np.zeros((0, 3)))).shape == (0, 3)
