"""The GraspSplats on-disk data-set format: a folder of images plus ``dataset.json``.

See ``docs/dataset-format.md`` for the format itself. ``save_dataset`` writes a set
atomically (a temporary sibling folder renamed into place); ``load_dataset`` validates
everything it reads and raises :class:`~robot_io.validate.DatasetError` naming the file, the
problem and the fix rather than returning a half-broken set.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robot_io.files import swap_folder
from robot_io.frame import Frame, Labels
from robot_io.progress import ProgressFn, no_progress
from robot_io.validate import (
    DatasetError,
    DatasetExistsError,
    check_depth_plausible,
    check_depth_scale,
    check_frame,
    check_intrinsics,
    check_label_ids,
    check_pose,
    is_number,
    valid_depth_median,
)

FORMAT_TAG = "graspsplats-dataset"
FORMAT_VERSION = 1
INDEX_FILE = "dataset.json"
MAX_DEPTH_UNITS = 65535  # uint16 PNG


@dataclass(frozen=True, eq=False)
class Dataset:
    """A loaded data set: posed RGB-D frames (depth already in metres) and their metadata."""

    frames: tuple[Frame, ...]
    depth_scale: float = 0.001  # [m per stored depth unit] of the source files
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None  # folder it was read from; None for an in-memory set

    @property
    def cameras(self) -> list[str]:
        """Camera names in order of first appearance."""
        return list(dict.fromkeys(f.camera for f in self.frames))

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[Frame]:
        return iter(self.frames)

    def __getitem__(self, i: int) -> Frame:
        return self.frames[i]


# --- image I/O (module-level so tests can inject failures) -----------------------------


def _write_image(path: Path, image: np.ndarray, params: Sequence[int] = ()) -> None:
    if not cv2.imwrite(str(path), image, list(params)):
        raise OSError(f"{path}: OpenCV could not write the image (disk full or bad path?)")


def _read_image(path: Path) -> np.ndarray | None:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


def read_color(path: Path, where: str) -> np.ndarray:
    """An 8-bit colour image file as RGB [H, W, 3] uint8 (grey and alpha are converted)."""
    img = _read_existing(path, where)
    if img.dtype != np.uint8:
        raise DatasetError(
            f"{path}: colour image is {img.dtype}, expected 8-bit. Save colour as 8-bit PNG/JPG."
        )
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_units(path: Path, where: str) -> np.ndarray:
    """A 16-bit single-channel depth PNG as uint16 [H, W] raw units."""
    img = _read_existing(path, where)
    if img.dtype != np.uint16 or img.ndim != 2:
        chans = 1 if img.ndim == 2 else img.shape[2]
        raise DatasetError(
            f"{path}: depth image is {img.dtype} with {chans} channel(s), expected a 16-bit "
            "single-channel PNG (8-bit depth loses the range; was it saved through a viewer?). "
            "Re-export depth as uint16 in units of depth_scale."
        )
    return img


def _read_existing(path: Path, where: str) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(
            f"{path}: file missing (referenced by {where}). Restore it, or remove the frame "
            "from the data set."
        )
    img = _read_image(path)
    if img is None:
        raise DatasetError(
            f"{path}: not a readable image (truncated or wrong format; referenced by {where})."
        )
    return img


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


# --- save -------------------------------------------------------------------------------


def save_dataset(
    frames: Sequence[Frame],
    path: str | os.PathLike[str],
    *,
    depth_scale: float = 0.001,
    meta: dict[str, Any] | None = None,
    overwrite: bool = False,
    color_format: str = "png",
    jpeg_quality: int = 95,
    progress: ProgressFn = no_progress,
) -> Path:
    """Write ``frames`` as a data set folder at ``path`` and return that path.

    Depth is stored as uint16 in units of ``depth_scale`` metres (rounded; 0 = invalid).
    Frames sharing a camera name must share its size and ``K``. The set is written into a
    temporary sibling folder and renamed into place, so ``path`` is either absent/unchanged
    or complete. An existing non-empty data set is replaced only with ``overwrite=True``;
    a non-empty folder that is not a data set is never replaced.
    """
    # abspath, not resolve: "." must get a real name for its sibling, but a symlinked
    # destination should stay a link target chosen by the user.
    path = Path(os.path.abspath(path))
    depth_scale = check_depth_scale(depth_scale, "save_dataset")
    if color_format not in ("png", "jpg"):
        raise DatasetError(f"save_dataset: color_format {color_format!r}; use 'png' or 'jpg'.")
    frames = list(frames)
    if not frames:
        raise DatasetError("save_dataset: no frames given; a data set needs at least one.")
    check_destination(path, overwrite)

    cameras: dict[str, dict[str, Any]] = {}
    cam_first: dict[str, int] = {}
    object_names: list[str] = []
    part_names: list[str] = []
    for i, f in enumerate(frames):
        where = f"save_dataset: frame {i}"
        check_frame(f, where)
        cam = {"width": f.width, "height": f.height, "K": np.asarray(f.K, np.float64).tolist()}
        if f.camera not in cameras:
            cameras[f.camera], cam_first[f.camera] = cam, i
        elif cameras[f.camera] != cam:
            raise DatasetError(
                f"{where}: camera {f.camera!r} has a different size or K than in frame "
                f"{cam_first[f.camera]}. The format stores one intrinsics per camera name; give "
                "frames with different intrinsics different camera names."
            )
        d = np.asarray(f.depth, np.float64)
        ok = np.isfinite(d) & (d > 0)
        if ok.any() and d[ok].max() / depth_scale > MAX_DEPTH_UNITS + 0.5:
            raise DatasetError(
                f"{where}: depth up to {d[ok].max():.3f} m does not fit 16 bits at depth_scale = "
                f"{depth_scale:g} m (max {MAX_DEPTH_UNITS * depth_scale:.3f} m). Use a larger "
                "depth_scale or clear the far depth to 0."
            )
        if f.labels is not None:
            for n in f.labels.object_names:
                if n not in object_names:
                    object_names.append(n)
            for n in f.labels.part_names:
                if n not in part_names:
                    part_names.append(n)
    for kind, names in (("object", object_names), ("part", part_names)):
        if len(names) > MAX_DEPTH_UNITS + 1:
            raise DatasetError(
                f"save_dataset: {len(names)} {kind} names do not fit uint16 label images."
            )

    try:
        meta_json = json.loads(json.dumps(meta or {}, default=_json_default, allow_nan=False))
    except (TypeError, ValueError) as e:
        raise DatasetError(
            f"save_dataset: meta is not JSON-serialisable ({e}). Keep meta to dicts, lists, "
            "strings, finite numbers and numpy arrays."
        ) from None

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.partial-{uuid.uuid4().hex[:8]}"
    try:
        has_labels = any(f.labels is not None for f in frames)
        for sub in ("rgb", "depth") + (("labels",) if has_labels else ()):
            (tmp / sub).mkdir(parents=True)
        entries = []
        ext = "jpg" if color_format == "jpg" else "png"
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if ext == "jpg" else []
        n = len(frames)
        for i, f in enumerate(frames):
            entry: dict[str, Any] = {
                "rgb": f"rgb/{i:06d}.{ext}",
                "depth": f"depth/{i:06d}.png",
                "camera": f.camera,
                "T_world_cam": np.asarray(f.T_world_cam, np.float64).tolist(),
                "stamp": float(f.stamp),
            }
            _write_image(tmp / entry["rgb"], cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR), params)
            _write_image(tmp / entry["depth"], _quantise_depth(f.depth, depth_scale))
            if f.labels is not None:
                entry["labels"] = {
                    "object": f"labels/{i:06d}_obj.png",
                    "part": f"labels/{i:06d}_part.png",
                }
                lab = f.labels
                for key, ids, names, table in (
                    ("object", lab.object_ids, lab.object_names, object_names),
                    ("part", lab.part_ids, lab.part_names, part_names),
                ):
                    # Frames may name their ids differently; store global ids.
                    lut = np.array([table.index(nm) for nm in names], dtype=np.uint16)
                    _write_image(tmp / entry["labels"][key], lut[np.asarray(ids)])
            entries.append(entry)
            progress("save", i + 1, n)
        index: dict[str, Any] = {
            "format": FORMAT_TAG,
            "version": FORMAT_VERSION,
            "depth_scale": depth_scale,
            "cameras": cameras,
        }
        if has_labels:
            index["label_names"] = {"objects": object_names, "parts": part_names}
        index["meta"] = meta_json
        (tmp / INDEX_FILE).write_text(_format_index(index, entries), encoding="utf-8")
        swap_folder(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _quantise_depth(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    d = np.asarray(depth, np.float64)
    ok = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape, np.uint16)
    out[ok] = np.rint(d[ok] / depth_scale).astype(np.uint16)
    return out


def check_destination(path: str | os.PathLike[str], overwrite: bool = False) -> None:
    """Raise :class:`DatasetExistsError` unless ``save_dataset(..., path)`` may write there."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise DatasetExistsError(f"{path}: exists and is not a folder; choose another path.")
    if not any(path.iterdir()):
        return
    if not (path / INDEX_FILE).is_file():
        raise DatasetExistsError(
            f"{path}: folder is not empty and is not a data set (no {INDEX_FILE}); refusing to "
            "replace it. Choose a new or empty folder."
        )
    if not overwrite:
        raise DatasetExistsError(
            f"{path}: a data set already exists here. Pass overwrite=True (CLI: --overwrite) "
            "to replace it, or choose another folder."
        )


def _format_index(index: dict[str, Any], entries: list[dict[str, Any]]) -> str:
    # One frame per line: readable and diff-able without the matrices taking 20 lines each.
    # json.dumps writes floats with repr(), which round-trips float64 exactly.
    def dumps(v: Any) -> str:
        return json.dumps(v, allow_nan=False, ensure_ascii=False)

    lines = [f"  {dumps(k)}: {dumps(v)}," for k, v in index.items()]
    frames = ",\n".join(f"    {dumps(e)}" for e in entries)
    return "{\n" + "\n".join(lines) + '\n  "frames": [\n' + frames + "\n  ]\n}\n"


# --- load -------------------------------------------------------------------------------


def load_dataset(
    path: str | os.PathLike[str],
    *,
    stride: int = 1,
    max_frames: int | None = None,
    progress: ProgressFn = no_progress,
    allow_outside: bool = False,
) -> Dataset:
    """Load and validate a data set folder (or its ``dataset.json``); depth comes back in metres.

    ``stride``/``max_frames`` pick every ``stride``-th frame, at most ``max_frames`` of them;
    frames not picked are neither read nor checked. Raises :class:`DatasetError` for any
    malformed content, naming the file and the fix.

    Image paths in the index are relative to the folder: an absolute path, or one that leads
    out of the folder (``../``, or a symlink resolving outside), is refused unless
    ``allow_outside=True``. Two picked frames naming the same image file are refused.
    """
    root = Path(path)
    if root.name == INDEX_FILE and root.is_file():
        root = root.parent
    index_path = root / INDEX_FILE
    index = _read_index(index_path)
    W = str(index_path)

    depth_scale = check_depth_scale(index.get("depth_scale"), W)
    cameras = _parse_cameras(index.get("cameras"), W)
    label_names = _parse_label_names(index.get("label_names"), W)
    meta = index.get("meta", {})
    if not isinstance(meta, dict):
        raise DatasetError(f"{W}: 'meta' must be an object (dict), got {type(meta).__name__}.")
    entries = index.get("frames")
    if not isinstance(entries, list):
        raise DatasetError(f"{W}: 'frames' is missing or not a list. Add the list of frames.")
    if not entries:
        raise DatasetError(f"{W}: 'frames' is empty; a data set needs at least one frame.")
    picked = select_indices(len(entries), stride, max_frames, "load_dataset")
    real_root = _resolve(root, W)
    seen: dict[Path, tuple[int, str]] = {}  # resolved image file -> (frame, key) naming it

    def frame_file(i: int, key: str, raw: Any) -> Path:
        where = f"{W} frame {i}"
        p, real = _frame_path(root, real_root, raw, where, key, allow_outside)
        if real in seen:
            j, other = seen[real]
            raise DatasetError(
                f"{where}: {key!r} {raw!r} is the same file as frame {j}'s {other!r}; every "
                "frame needs its own images. Fix the paths in the index."
            )
        seen[real] = (i, key)
        return p

    frames: list[Frame] = []
    medians: list[float] = []
    n = len(picked)
    for done, i in enumerate(picked):
        e = entries[i]
        where = f"{W} frame {i}"
        if not isinstance(e, dict):
            raise DatasetError(f"{where}: a frame must be an object, got {type(e).__name__}.")
        for key in ("rgb", "depth", "camera", "T_world_cam"):
            if key not in e:
                raise DatasetError(f"{where}: missing key {key!r}. Every frame needs it.")
        cam_name = e["camera"]
        if not isinstance(cam_name, str) or cam_name not in cameras:
            raise DatasetError(
                f"{where}: camera {cam_name!r} is not declared in 'cameras' "
                f"(declared: {sorted(cameras)}). Add it there."
            )
        width, height, K = cameras[cam_name]
        T_world_cam = check_pose(e["T_world_cam"], where)
        stamp = e.get("stamp", 0.0)
        if not is_number(stamp) or not math.isfinite(stamp):
            raise DatasetError(f"{where}: stamp {stamp!r} is not a finite number of seconds.")
        raw_labels = e.get("labels")
        if raw_labels is not None and (
            not isinstance(raw_labels, dict)
            or "object" not in raw_labels
            or "part" not in raw_labels
        ):
            raise DatasetError(
                f'{where}: \'labels\' must be {{"object": path, "part": path}} (both id images).'
            )

        rgb_path = frame_file(i, "rgb", e["rgb"])
        depth_path = frame_file(i, "depth", e["depth"])
        label_paths = None
        if raw_labels is not None:
            label_paths = tuple(
                frame_file(i, f"labels.{k}", raw_labels[k]) for k in ("object", "part")
            )
        rgb = read_color(rgb_path, where)
        if rgb.shape[:2] != (height, width):
            raise DatasetError(
                f"{rgb_path}: colour image is {rgb.shape[1]}x{rgb.shape[0]} but camera "
                f"{cam_name!r} declares {width}x{height} (width x height). Fix the camera's "
                "size in dataset.json or the image."
            )
        units = read_depth_units(depth_path, where)
        if units.shape != rgb.shape[:2]:
            raise DatasetError(
                f"{depth_path}: depth image is {units.shape[1]}x{units.shape[0]} but its colour "
                f"image {rgb_path.name} is {rgb.shape[1]}x{rgb.shape[0]}. Depth must be "
                "registered to colour at the same size."
            )
        depth = (units.astype(np.float64) * depth_scale).astype(np.float32)
        med = valid_depth_median(depth)
        if med is not None:
            medians.append(med)

        labels = None
        if label_paths is not None:
            labels = _load_labels(label_paths, label_names, rgb.shape[:2], where)
        frames.append(
            Frame(
                rgb=rgb,
                depth=depth,
                K=K.copy(),
                T_world_cam=T_world_cam,
                stamp=float(stamp),
                camera=str(cam_name),
                labels=labels,
            )
        )
        progress("load", done + 1, n)

    check_depth_plausible(medians, depth_scale, f"{W} (depth_scale)", n)
    return Dataset(frames=tuple(frames), depth_scale=depth_scale, meta=meta, path=root)


def select_indices(n: int, stride: int, max_frames: int | None, where: str) -> list[int]:
    """Indices ``0, stride, 2*stride, ...`` below ``n``, at most ``max_frames`` of them."""
    if not isinstance(stride, int) or stride < 1:
        raise DatasetError(f"{where}: stride must be an integer >= 1, got {stride!r}.")
    if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
        raise DatasetError(
            f"{where}: max_frames must be None or an integer >= 1, got {max_frames!r}."
        )
    picked = list(range(0, n, stride))
    return picked if max_frames is None else picked[:max_frames]


def _read_index(index_path: Path) -> dict[str, Any]:
    if not index_path.is_file():
        raise DatasetError(
            f"{index_path}: not found, so {index_path.parent} is not a GraspSplats data set. "
            "To read a 7-Scenes folder or a single RGB-D frame use robot_io.importers.load_any "
            "(CLI: graspsplats dataset import SRC DEST)."
        )
    try:
        index = json.loads(index_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise DatasetError(
            f"{index_path}: invalid JSON at line {e.lineno} column {e.colno} ({e.msg}). Fix the "
            "file or re-save the data set."
        ) from None
    except UnicodeDecodeError:
        raise DatasetError(f"{index_path}: not UTF-8 text; is it really a dataset.json?") from None
    if not isinstance(index, dict):
        raise DatasetError(f"{index_path}: top level must be a JSON object.")
    tag = index.get("format")
    if tag != FORMAT_TAG:
        raise DatasetError(
            f"{index_path}: 'format' is {tag!r}, expected {FORMAT_TAG!r}; this is not a "
            "GraspSplats data set index."
        )
    version = index.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise DatasetError(f"{index_path}: 'version' is {version!r}; expected an integer.")
    if version > FORMAT_VERSION:
        raise DatasetError(
            f"{index_path}: format version {version} is newer than this GraspSplats reads "
            f"(up to {FORMAT_VERSION}). Upgrade GraspSplats."
        )
    if version != FORMAT_VERSION:
        raise DatasetError(
            f"{index_path}: format version {version} is not supported (this reads version "
            f"{FORMAT_VERSION})."
        )
    return index


def _parse_cameras(raw: Any, W: str) -> dict[str, tuple[int, int, np.ndarray]]:
    if not isinstance(raw, dict) or not raw:
        raise DatasetError(
            f"{W}: 'cameras' is missing or empty. Declare each camera as "
            '{"name": {"width": W, "height": H, "K": [[fx,0,cx],[0,fy,cy],[0,0,1]]}}.'
        )
    out = {}
    for name, cam in raw.items():
        where = f"{W} camera {name!r}"
        if not isinstance(cam, dict):
            raise DatasetError(f"{where}: must be an object with width, height and K.")
        for key in ("width", "height", "K"):
            if key not in cam:
                raise DatasetError(f"{where}: missing {key!r}.")
        w, h = cam["width"], cam["height"]
        if not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in (w, h)):
            raise DatasetError(
                f"{where}: width/height must be positive integers (pixels), got {w!r}/{h!r}."
            )
        out[name] = (w, h, check_intrinsics(cam["K"], where))
    return out


def _parse_label_names(raw: Any, W: str) -> tuple[tuple[str, ...], tuple[str, ...]] | None:
    if raw is None:
        return None
    ok = (
        isinstance(raw, dict)
        and all(isinstance(raw.get(k), list) for k in ("objects", "parts"))
        and all(isinstance(n, str) for k in ("objects", "parts") for n in raw[k])
    )
    if not ok:
        raise DatasetError(
            f'{W}: \'label_names\' must be {{"objects": [names], "parts": [names]}} with '
            'string names, "background" first.'
        )
    return tuple(raw["objects"]), tuple(raw["parts"])


def _frame_path(
    root: Path, real_root: Path, raw: Any, where: str, key: str, allow_outside: bool
) -> tuple[Path, Path]:
    """``root / raw`` for an image path of the index, and where it resolves to; refused
    when it leaves the folder."""
    if not isinstance(raw, str) or not raw.strip():
        raise DatasetError(
            f"{where}: {key!r} is {raw!r}; expected a file path (a string) relative to the "
            "data set folder."
        )
    p = root / raw
    real = _resolve(p, where)
    if allow_outside:
        return p, real
    if Path(raw).is_absolute():
        raise DatasetError(
            f"{where}: {key!r} path {raw!r} is absolute; image paths must be relative to the "
            "data set folder (a data set reads no file outside it). Copy the file into the "
            "folder and name it relative to it."
        )
    if not real.is_relative_to(real_root):
        raise DatasetError(
            f"{where}: {key!r} path {raw!r} leads outside the data set folder (to {real}); a "
            "data set reads no file outside its folder. Copy the file into the folder."
        )
    return p, real


def _resolve(p: Path, where: str) -> Path:
    try:
        return p.resolve()
    except (OSError, RuntimeError) as e:  # a symlink loop
        raise DatasetError(f"{where}: {p} cannot be resolved ({e}).") from None


def _load_labels(
    paths: tuple[Path, ...],
    label_names: tuple[tuple[str, ...], tuple[str, ...]] | None,
    shape: tuple[int, ...],
    where: str,
) -> Labels:
    if label_names is None:
        raise DatasetError(
            f"{where}: has labels but the index has no 'label_names'. Add "
            '"label_names": {"objects": [...], "parts": [...]} so ids have names.'
        )
    ids = []
    for p, names in zip(paths, label_names, strict=True):
        img = _read_existing(p, where)
        if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
            raise DatasetError(
                f"{p}: label image must be single-channel uint16 (or uint8) ids, got "
                f"{img.dtype} with shape {list(img.shape)}."
            )
        check_label_ids(img, names, str(p), shape)
        ids.append(img.astype(np.int32))
    return Labels(
        object_ids=ids[0],
        part_ids=ids[1],
        object_names=label_names[0],
        part_names=label_names[1],
    )
