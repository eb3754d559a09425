"""The on-disk data-set format: exact round trip, atomic save, clear errors on bad sets."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

import robot_io.dataset as ds
from robot_io.dataset import Dataset, load_dataset, save_dataset
from robot_io.frame import Frame, Labels
from robot_io.geometry import look_at
from robot_io.validate import DatasetError, DatasetExistsError

H, W = 24, 32
OBJECTS = ("background", "mug", "box")
PARTS = ("background", "mug/handle", "mug/body", "box/lid")


def make_frames(n: int = 3, labels: bool = True, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        mm = rng.integers(300, 2000, size=(H, W))
        mm[rng.random((H, W)) < 0.1] = 0
        # "Already a multiple of 1 mm" as a float32: the value load produces from mm units.
        depth = (mm.astype(np.float64) * 0.001).astype(np.float32)
        K = np.array([[30.123456789, 0.0, 15.5], [0.0, 29.987654321, 11.75], [0.0, 0.0, 1.0]])
        T = look_at(rng.normal(size=3) + np.array([0, 0, 1.0]), np.array([0.01, 0.02, 0.03]))
        lab = None
        if labels:
            obj = rng.integers(0, len(OBJECTS), size=(H, W)).astype(np.int32)
            part = rng.integers(0, len(PARTS), size=(H, W)).astype(np.int32)
            lab = Labels(obj, part, OBJECTS, PARTS)
        frames.append(
            Frame(
                rgb=rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8),
                depth=depth,
                K=K,
                T_world_cam=T,
                stamp=0.1 * i + 1e-9,
                camera="wrist" if i % 2 else "left",
                labels=lab,
            )
        )
    return frames


@pytest.fixture
def good_set(tmp_path: Path) -> Path:
    return save_dataset(make_frames(), tmp_path / "set", meta={"scene": "unit"})


def test_round_trip_is_exact(tmp_path: Path) -> None:
    frames = make_frames()
    meta = {"scene": {"objects": ["mug"], "T": np.eye(4)}, "source": "test"}
    calls = []
    out = save_dataset(frames, tmp_path / "set", meta=meta, progress=lambda *a: calls.append(a))
    assert calls[-1] == ("save", 3, 3)
    loaded = load_dataset(out)
    assert isinstance(loaded, Dataset)
    assert loaded.path == out
    assert loaded.depth_scale == 0.001
    assert loaded.cameras == ["left", "wrist"]
    assert loaded.meta == {"scene": {"objects": ["mug"], "T": np.eye(4).tolist()}, "source": "test"}
    assert len(loaded) == 3
    for a, b in zip(frames, loaded, strict=True):
        assert b.rgb.dtype == np.uint8 and np.array_equal(a.rgb, b.rgb)
        assert b.depth.dtype == np.float32 and np.array_equal(a.depth, b.depth)
        assert np.array_equal(a.K, b.K)
        assert np.array_equal(a.T_world_cam, b.T_world_cam)
        assert a.stamp == b.stamp and a.camera == b.camera
        assert b.labels is not None and a.labels is not None
        assert np.array_equal(a.labels.object_ids, b.labels.object_ids)
        assert np.array_equal(a.labels.part_ids, b.labels.part_ids)
        assert b.labels.object_names == OBJECTS and b.labels.part_names == PARTS


def test_depth_is_quantised_to_depth_scale(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    f = make_frames(1, labels=False)[0]
    depth = rng.uniform(0.2, 3.0, size=(H, W)).astype(np.float32)
    depth[0, 0], depth[0, 1], depth[0, 2] = np.nan, np.inf, -1.0
    f = Frame(f.rgb, depth, f.K, f.T_world_cam)
    back = load_dataset(save_dataset([f], tmp_path / "s", depth_scale=0.0005))[0].depth
    assert back[0, 0] == 0 and back[0, 1] == 0 and back[0, 2] == 0
    ok = np.isfinite(depth) & (depth > 0)
    assert np.abs(back[ok] - depth[ok]).max() <= 0.00025 + 1e-6


def test_labels_with_different_names_per_frame_are_merged(tmp_path: Path) -> None:
    a, b = make_frames(2)
    ids = np.ones((H, W), np.int32)
    a = Frame(
        a.rgb,
        a.depth,
        a.K,
        a.T_world_cam,
        labels=Labels(ids, ids, ("background", "mug"), ("background", "mug/handle")),
    )
    b = Frame(
        b.rgb,
        b.depth,
        b.K,
        b.T_world_cam,
        labels=Labels(ids, ids, ("background", "box"), ("background", "box/lid")),
    )
    la, lb = (f.labels for f in load_dataset(save_dataset([a, b], tmp_path / "s")))
    assert la.object_names == lb.object_names == ("background", "mug", "box")
    assert la.object_names[la.object_ids[0, 0]] == "mug"
    assert lb.object_names[lb.object_ids[0, 0]] == "box"
    assert lb.part_names[lb.part_ids[0, 0]] == "box/lid"


def test_jpg_colour_and_stride(tmp_path: Path) -> None:
    frames = make_frames(5, labels=False)
    out = save_dataset(frames, tmp_path / "s", color_format="jpg")
    assert (out / "rgb" / "000000.jpg").is_file()
    sub = load_dataset(out, stride=2, max_frames=2)
    assert len(sub) == 2
    assert np.array_equal(sub[1].T_world_cam, frames[2].T_world_cam)
    assert sub[0].rgb.shape == (H, W, 3)


def test_refuses_to_overwrite_unless_asked(tmp_path: Path, good_set: Path) -> None:
    with pytest.raises(DatasetExistsError, match="overwrite=True"):
        save_dataset(make_frames(1), good_set)
    save_dataset(make_frames(1, seed=5), good_set, overwrite=True)
    assert len(load_dataset(good_set)) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]  # no temp/old left behind


def test_never_replaces_a_folder_that_is_not_a_dataset(tmp_path: Path) -> None:
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("x")
    with pytest.raises(DatasetExistsError, match="not a data set"):
        save_dataset(make_frames(1), precious, overwrite=True)
    assert (precious / "thesis.tex").read_text() == "x"
    empty = tmp_path / "empty"
    empty.mkdir()
    save_dataset(make_frames(1), empty)
    assert len(load_dataset(empty)) == 1


def _fail_on_call(n: int, real: Callable) -> Callable:
    count = {"n": 0}

    def writer(*args, **kwargs):
        count["n"] += 1
        if count["n"] == n:
            raise OSError("disk full (injected)")
        return real(*args, **kwargs)

    return writer


def test_failed_save_leaves_no_destination(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # 4 images per labelled frame; the 9th write is the 3rd frame's colour image.
    monkeypatch.setattr(ds, "_write_image", _fail_on_call(9, ds._write_image))
    with pytest.raises(OSError, match="injected"):
        save_dataset(make_frames(4), tmp_path / "set")
    assert list(tmp_path.iterdir()) == []


def test_failed_overwrite_keeps_the_old_set(
    tmp_path: Path, good_set: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(ds, "_write_image", _fail_on_call(3, ds._write_image))
    with pytest.raises(OSError, match="injected"):
        save_dataset(make_frames(4, seed=9), good_set, overwrite=True)
    assert len(load_dataset(good_set)) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]


def test_save_rejects_bad_frames(tmp_path: Path) -> None:
    f = make_frames(2, labels=False)
    sheared = f[0].T_world_cam.copy()
    sheared[:3, :3] *= 1.5
    with pytest.raises(DatasetError, match=r"frame 0.*not orthonormal"):
        save_dataset([Frame(f[0].rgb, f[0].depth, f[0].K, sheared)], tmp_path / "a")
    other_K = f[1].K.copy()
    other_K[0, 0] += 1
    g = Frame(f[1].rgb, f[1].depth, other_K, f[1].T_world_cam, camera=f[0].camera)
    with pytest.raises(DatasetError, match="different camera names"):
        save_dataset([f[0], g], tmp_path / "b")
    far = Frame(f[0].rgb, f[0].depth * 100, f[0].K, f[0].T_world_cam)
    with pytest.raises(DatasetError, match="does not fit 16 bits"):
        save_dataset([far], tmp_path / "c")
    with pytest.raises(DatasetError, match="no frames"):
        save_dataset([], tmp_path / "d")
    with pytest.raises(DatasetError, match="JSON-serialisable"):
        save_dataset(f, tmp_path / "e", meta={"x": object()})
    assert list(tmp_path.iterdir()) == []


# --- corrupted sets: each gives a DatasetError naming the file and the problem ----------


def _edit_index(root: Path, fn: Callable[[dict], None]) -> None:
    p = root / "dataset.json"
    index = json.loads(p.read_text())
    fn(index)
    p.write_text(json.dumps(index))


def _pose(i: int, fn: Callable[[np.ndarray], None]) -> Callable[[dict], None]:
    def edit(index: dict) -> None:
        T = np.array(index["frames"][i]["T_world_cam"])
        fn(T)
        index["frames"][i]["T_world_cam"] = T.tolist()

    return edit


def _K(fn: Callable[[dict], None]) -> Callable[[dict], None]:
    return lambda index: fn(index["cameras"]["left"])


def _set(arr: np.ndarray, idx: tuple, value: float) -> None:
    arr[idx] = value


def _write(rel: str, img: np.ndarray) -> Callable[[Path], None]:
    return lambda root: cv2.imwrite(str(root / rel), img)


def _all_depth_zero(root: Path) -> None:
    for p in (root / "depth").iterdir():
        cv2.imwrite(str(p), np.zeros((H, W), np.uint16))


CORRUPTIONS: dict[str, tuple[Callable[[Path], None], str, str]] = {
    # name: (corrupt(root), file named in the message, problem in the message)
    "no index": (lambda r: (r / "dataset.json").unlink(), "dataset.json", "not found"),
    "bad json": (
        lambda r: (r / "dataset.json").write_text("{oops"),
        "dataset.json",
        "invalid JSON at line 1",
    ),
    "wrong tag": (
        lambda r: _edit_index(r, lambda i: i.update(format="nerf")),
        "dataset.json",
        "'format'",
    ),
    "newer version": (
        lambda r: _edit_index(r, lambda i: i.update(version=2)),
        "dataset.json",
        "newer",
    ),
    "no colour": (lambda r: (r / "rgb/000001.png").unlink(), "000001.png", "file missing"),
    "no depth": (lambda r: (r / "depth/000002.png").unlink(), "depth/000002.png", "file missing"),
    "broken colour": (
        lambda r: (r / "rgb/000001.png").write_bytes(b"\x89PNG garbage"),
        "000001.png",
        "not a readable image",
    ),
    "depth size": (
        _write("depth/000001.png", np.ones((H, W - 2), np.uint16)),
        "depth/000001.png",
        "registered",
    ),
    "camera size": (
        lambda r: _edit_index(r, _K(lambda c: c.update(width=W + 1))),
        "rgb/000000.png",
        "declares",
    ),
    "scaled rotation": (
        lambda r: _edit_index(r, _pose(1, lambda T: _set(T, (0, 0), 1.3))),
        "dataset.json frame 1",
        "not orthonormal",
    ),
    "reflection": (
        lambda r: _edit_index(r, _pose(0, lambda T: T.__setitem__((slice(0, 3), 0), -T[:3, 0]))),
        "dataset.json frame 0",
        "determinant",
    ),
    "last row": (
        lambda r: _edit_index(r, _pose(2, lambda T: _set(T, (3, 0), 0.5))),
        "dataset.json frame 2",
        "last row",
    ),
    "nan pose": (
        lambda r: _edit_index(r, _pose(1, lambda T: _set(T, (0, 3), np.nan))),
        "dataset.json frame 1",
        "NaN",
    ),
    "inf K": (
        lambda r: _edit_index(r, _K(lambda c: c["K"][0].__setitem__(2, float("inf")))),
        "camera 'left'",
        "NaN or infinity",
    ),
    "K shape": (
        lambda r: _edit_index(r, _K(lambda c: c.update(K=[[1, 0, 0], [0, 1, 0]]))),
        "camera 'left'",
        "expected 3x3",
    ),
    "focal": (
        lambda r: _edit_index(r, _K(lambda c: c["K"][1].__setitem__(1, -5.0))),
        "camera 'left'",
        "non-positive focal",
    ),
    "km scale": (
        lambda r: _edit_index(r, lambda i: i.update(depth_scale=1.0)),
        "dataset.json",
        "try depth_scale = 0.001",
    ),
    "zero scale": (
        lambda r: _edit_index(r, lambda i: i.update(depth_scale=0)),
        "dataset.json",
        "positive number",
    ),
    "8-bit depth": (
        _write("depth/000000.png", np.full((H, W), 100, np.uint8)),
        "depth/000000.png",
        "16-bit",
    ),
    "all invalid": (_all_depth_zero, "dataset.json", "all invalid"),
    "no frames": (lambda r: _edit_index(r, lambda i: i.update(frames=[])), "dataset.json", "empty"),
    "label ids": (
        lambda r: _edit_index(r, lambda i: i["label_names"]["parts"].pop()),
        "000000_part.png",
        "label ids span 0..3",
    ),
    "no label names": (
        lambda r: _edit_index(r, lambda i: i.pop("label_names")),
        "dataset.json frame 0",
        "label_names",
    ),
    "unknown camera": (
        lambda r: _edit_index(r, lambda i: i["frames"][0].update(camera="ghost")),
        "dataset.json frame 0",
        "not declared",
    ),
    "missing pose": (
        lambda r: _edit_index(r, lambda i: i["frames"][1].pop("T_world_cam")),
        "dataset.json frame 1",
        "T_world_cam",
    ),
    # Numeric fields hold numbers: a string or a bool is refused, not converted.
    "string scale": (
        lambda r: _edit_index(r, lambda i: i.update(depth_scale="0.001")),
        "dataset.json",
        "depth_scale is '0.001' (a str)",
    ),
    "bool scale": (
        lambda r: _edit_index(r, lambda i: i.update(depth_scale=True)),
        "dataset.json",
        "depth_scale is True (a bool)",
    ),
    "string in K": (
        lambda r: _edit_index(r, _K(lambda c: c["K"][0].__setitem__(0, "30.1"))),
        "camera 'left'",
        "K holds '30.1' (str), not a number",
    ),
    "bool in pose": (
        lambda r: _edit_index(r, lambda i: i["frames"][2]["T_world_cam"][3].__setitem__(3, True)),
        "dataset.json frame 2",
        "T_world_cam holds True (bool), not a number",
    ),
    "bool stamp": (
        lambda r: _edit_index(r, lambda i: i["frames"][1].update(stamp=True)),
        "dataset.json frame 1",
        "stamp True",
    ),
    "string width": (
        lambda r: _edit_index(r, _K(lambda c: c.update(width="32"))),
        "camera 'left'",
        "width/height must be positive integers",
    ),
    "list camera name": (
        lambda r: _edit_index(r, lambda i: i["frames"][0].update(camera=["left"])),
        "dataset.json frame 0",
        "not declared",
    ),
}


@pytest.mark.parametrize("name", sorted(CORRUPTIONS))
def test_corrupted_set_gives_clear_error(good_set: Path, name: str) -> None:
    corrupt, file_part, problem = CORRUPTIONS[name]
    corrupt(good_set)
    with pytest.raises(DatasetError) as info:
        load_dataset(good_set)
    msg = str(info.value)
    assert file_part in msg, msg
    assert problem in msg, msg
    assert str(good_set) in msg, msg
