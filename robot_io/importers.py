"""Read other RGB-D layouts into a :class:`~robot_io.dataset.Dataset`.

- :func:`import_7scenes`: Microsoft 7-Scenes / tsdf-fusion sequences
  (``frame-NNNNNN.{color.jpg,depth.png,pose.txt}`` + ``camera-intrinsics.txt``).
- :func:`import_rgbd_frame`: one colour + depth image pair with intrinsics (GraspNet's
  ``meta.mat``, or K as an array / small JSON / text file).
- :func:`load_any`: pick one of the above, or :func:`~robot_io.dataset.load_dataset`, from
  what a folder contains.

Every importer validates like ``load_dataset`` does and raises ``DatasetError`` naming the
file and the fix.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from robot_io.dataset import (
    INDEX_FILE,
    Dataset,
    load_dataset,
    read_color,
    read_depth_units,
    select_indices,
)
from robot_io.frame import Frame
from robot_io.geometry import backproject, level_pose, reproject_depth
from robot_io.progress import ProgressFn, no_progress
from robot_io.validate import (
    DatasetError,
    check_depth_plausible,
    check_depth_scale,
    check_intrinsics,
    check_pose,
    valid_depth_median,
)

_7SCENES_POSE = re.compile(r"^frame-(\d+)\.pose\.txt$")
_7SCENES_INVALID = 65535  # Kinect "no reading" value, besides 0
_7SCENES_DEPTH_SCALE = 0.001  # millimetres

_LEVEL_POINTS = 10_000  # depth points a single frame's support plane is fitted on

# Files that may hold a single frame's intrinsics, in the order load_any tries them.
_INTRINSICS_FILES = ("meta.mat", "intrinsics.json", "camera.json", "camera-intrinsics.txt", "K.txt")


def import_7scenes(
    folder: str | os.PathLike[str],
    *,
    stride: int = 1,
    max_frames: int | None = None,
    depth_trunc_m: float | None = None,
    K: np.ndarray | None = None,
    fps: float = 30.0,
    camera: str = "kinect",
    color: str = "registered",
    progress: ProgressFn = no_progress,
) -> Dataset:
    """Read a 7-Scenes / tsdf-fusion sequence folder.

    ``color`` says how colour relates to depth: ``"registered"`` (the layout's convention:
    one ``K`` for both) or ``"kinect-v1"`` — Microsoft's 7-Scenes, whose colour comes from
    the Kinect's separate RGB camera (fx = fy = 525, about 2.5 cm beside the depth camera):
    depth is then reprojected into the colour camera, and frames carry its ``K`` and pose.

    Frames are taken in frame-number order, every ``stride``-th, at most ``max_frames``.
    Depth is uint16 millimetres with 0 and 65535 invalid; depth beyond ``depth_trunc_m`` is
    set invalid too. ``frame-N.pose.txt`` is T_world_cam in metres. ``K`` overrides
    ``camera-intrinsics.txt``. ``stamp`` is the frame number / ``fps``.
    """
    root = Path(folder)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder. Give the 7-Scenes sequence folder.")
    numbered = []
    for p in root.iterdir():
        m = _7SCENES_POSE.match(p.name)
        if m:
            numbered.append((int(m.group(1)), m.group(1)))
    if not numbered:
        raise DatasetError(
            f"{root}: no frame-NNNNNN.pose.txt files, so this is not a 7-Scenes sequence."
        )
    numbered.sort()
    picked = [numbered[i] for i in select_indices(len(numbered), stride, max_frames, str(root))]
    if depth_trunc_m is not None and not depth_trunc_m > 0:
        raise DatasetError(f"import_7scenes: depth_trunc_m must be > 0 m, got {depth_trunc_m!r}.")

    if K is None:
        k_path = root / "camera-intrinsics.txt"
        if not k_path.is_file():
            raise DatasetError(
                f"{k_path}: missing. Add it (3x3 K as text; 7-Scenes Kinect: fx = fy = 585, "
                "cx = 320, cy = 240) or pass K=..."
            )
        K = _read_intrinsics_file(k_path)[0]
    else:
        K = check_intrinsics(K, "import_7scenes K")

    if color not in COLOR_MODELS:
        raise DatasetError(
            f"import_7scenes: color must be one of {sorted(COLOR_MODELS)}, not {color!r}"
        )
    color_model = COLOR_MODELS[color]
    frames: list[Frame] = []
    medians: list[float] = []
    for done, (num, digits) in enumerate(picked):
        stem = root / f"frame-{digits}"
        pose_path = stem.with_name(stem.name + ".pose.txt")
        T_world_cam = check_pose(_load_matrix_text(pose_path, 16).reshape(4, 4), str(pose_path))
        color_path = stem.with_name(stem.name + ".color.jpg")
        if not color_path.exists() and stem.with_name(stem.name + ".color.png").exists():
            color_path = stem.with_name(stem.name + ".color.png")
        rgb = read_color(color_path, str(pose_path))
        depth_path = stem.with_name(stem.name + ".depth.png")
        units = read_depth_units(depth_path, str(pose_path))
        if units.shape != rgb.shape[:2]:
            raise DatasetError(
                f"{depth_path}: depth is {units.shape[1]}x{units.shape[0]} but colour "
                f"{color_path.name} is {rgb.shape[1]}x{rgb.shape[0]}; this importer needs "
                "them the same size. Resize colour to the depth size first."
            )
        depth = _units_to_metres(units, _7SCENES_DEPTH_SCALE, (_7SCENES_INVALID,), depth_trunc_m)
        K_frame = K
        if color_model is not None:
            K_color, T_depth_color = color_model(K)
            depth = reproject_depth(depth, K, K_color, T_depth_color, rgb.shape[:2])
            T_world_cam = T_world_cam @ T_depth_color
            K_frame = K_color
        med = valid_depth_median(depth)
        if med is not None:
            medians.append(med)
        frames.append(
            Frame(
                rgb=rgb,
                depth=depth,
                K=K_frame.copy(),
                T_world_cam=T_world_cam,
                stamp=num / fps,
                camera=camera,
            )
        )
        progress("import", done + 1, len(picked))
    check_depth_plausible(medians, _7SCENES_DEPTH_SCALE, f"{root} (depth in mm)", len(frames))
    meta = {
        "source": "7scenes",
        "source_path": str(root),
        "frame_numbers": [num for num, _ in picked],
        "depth_trunc_m": depth_trunc_m,
        "color": color,
    }
    return Dataset(frames=tuple(frames), depth_scale=_7SCENES_DEPTH_SCALE, meta=meta, path=root)


def _kinect_v1_color(K_depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # The Kinect v1's RGB camera has a shorter focal length than its IR (depth) camera and
    # sits about 2.5 cm to its right; 7-Scenes ships them unregistered. These nominal values
    # raised held-out PSNR on redkitchen by about 3 dB over treating colour as registered.
    K_color = np.array([[525.0, 0.0, K_depth[0, 2]], [0.0, 525.0, K_depth[1, 2]], [0, 0, 1.0]])
    T_depth_color = np.eye(4)
    T_depth_color[0, 3] = 0.025
    return K_color, T_depth_color


COLOR_MODELS = {"registered": None, "kinect-v1": _kinect_v1_color}


def import_rgbd_frame(
    color: str | os.PathLike[str],
    depth: str | os.PathLike[str],
    *,
    K: np.ndarray | str | os.PathLike[str] | None = None,
    meta_mat: str | os.PathLike[str] | None = None,
    depth_scale: float | None = None,
    T_world_cam: np.ndarray | None = None,
    depth_trunc_m: float | None = None,
    stamp: float = 0.0,
    camera: str = "camera",
) -> Dataset:
    """Read one colour + 16-bit depth image pair as a one-frame data set.

    Intrinsics come from ``K`` (a 3x3 array, or a path to a ``.json``/``.txt``/``.mat``
    file) or from ``meta_mat`` (GraspNet ``meta.mat``: ``intrinsic_matrix`` and
    ``factor_depth``, depth units per metre). ``depth_scale`` [m per unit] overrides the
    file's; without either it is 0.001 (millimetres). Without ``T_world_cam`` the frame is
    levelled (:func:`~robot_io.geometry.level_pose`): the world's +z is the normal of the
    dominant plane in the depth (the table), towards the camera, and z = 0 lies on it, as
    the project's world is.
    """
    color, depth = Path(color), Path(depth)
    file_scale = None
    if K is None and meta_mat is None:
        raise DatasetError(
            f"{color}: no intrinsics given. Pass K=[[fx,0,cx],[0,fy,cy],[0,0,1]], K=path to a "
            "JSON/text file, or meta_mat=path to a GraspNet meta.mat."
        )
    if meta_mat is not None:
        K_file, file_scale = _read_intrinsics_file(Path(meta_mat))
        if K is None:
            K = K_file
    if isinstance(K, (str, os.PathLike)):
        K, k_scale = _read_intrinsics_file(Path(K))
        file_scale = file_scale if k_scale is None else k_scale
    K = check_intrinsics(K, f"{color} intrinsics")
    if depth_scale is None:
        depth_scale = 0.001 if file_scale is None else file_scale
    depth_scale = check_depth_scale(depth_scale, f"{depth} (depth_scale)")
    if T_world_cam is not None:
        T_world_cam = check_pose(T_world_cam, f"{color} T_world_cam")

    rgb = read_color(color, "import_rgbd_frame")
    units = read_depth_units(depth, "import_rgbd_frame")
    if units.shape != rgb.shape[:2]:
        raise DatasetError(
            f"{depth}: depth is {units.shape[1]}x{units.shape[0]} but colour {color.name} is "
            f"{rgb.shape[1]}x{rgb.shape[0]}; depth must be registered to colour at the same size."
        )
    depth_m = _units_to_metres(units, depth_scale, (), depth_trunc_m)
    med = valid_depth_median(depth_m)
    check_depth_plausible([] if med is None else [med], depth_scale, f"{depth} (depth_scale)", 1)
    levelled = T_world_cam is None
    if levelled:
        # ~10k points fit the plane as well as all of them, in a fraction of the time.
        stride = max(1, round(np.sqrt(depth_m.size / _LEVEL_POINTS)))
        pts, _ = backproject(depth_m, K, stride=stride)
        if len(pts) < 3:
            raise DatasetError(f"{depth}: fewer than 3 valid depth pixels; nothing to build on.")
        T_world_cam = level_pose(pts)
    frame = Frame(
        rgb=rgb, depth=depth_m, K=K, T_world_cam=T_world_cam, stamp=float(stamp), camera=camera
    )
    meta = {
        "source": "rgbd_frame",
        "color": str(color),
        "depth": str(depth),
        "intrinsics": str(meta_mat if meta_mat is not None else "given"),
        "pose": "levelled on the dominant plane" if levelled else "given",
    }
    return Dataset(frames=(frame,), depth_scale=depth_scale, meta=meta, path=color.parent)


def load_any(
    path: str | os.PathLike[str],
    *,
    stride: int = 1,
    max_frames: int | None = None,
    depth_trunc_m: float | None = None,
    color: str = "registered",
    progress: ProgressFn = no_progress,
) -> Dataset:
    """Load a GraspSplats data set, a 7-Scenes sequence or a single RGB-D frame folder.

    ``color`` is passed to :func:`import_7scenes` (``"kinect-v1"`` for Microsoft 7-Scenes).

    Decided by what ``path`` contains: ``dataset.json``; ``frame-*.pose.txt``; or
    ``color.png``/``color.jpg`` + ``depth.png`` with intrinsics in one of meta.mat,
    intrinsics.json, camera.json, camera-intrinsics.txt, K.txt. ``stride``/``max_frames``
    subsample sequences; depth beyond ``depth_trunc_m`` [m] is set invalid.
    """
    p = Path(path)
    if p.is_file() and p.name == INDEX_FILE:
        p = p.parent
    if not p.is_dir():
        raise DatasetError(f"{p}: no such folder. Give a data set folder.")
    if depth_trunc_m is not None and not depth_trunc_m > 0:
        raise DatasetError(f"load_any: depth_trunc_m must be > 0 m, got {depth_trunc_m!r}.")
    if (p / INDEX_FILE).is_file():
        d = load_dataset(p, stride=stride, max_frames=max_frames, progress=progress)
        if depth_trunc_m is None:
            return d
        frames = tuple(
            dataclasses.replace(f, depth=np.where(f.depth > depth_trunc_m, np.float32(0), f.depth))
            for f in d.frames
        )
        return dataclasses.replace(d, frames=frames)
    if any(_7SCENES_POSE.match(c.name) for c in p.iterdir()):
        return import_7scenes(
            p,
            stride=stride,
            max_frames=max_frames,
            depth_trunc_m=depth_trunc_m,
            color=color,
            progress=progress,
        )
    color = next((p / n for n in ("color.png", "color.jpg") if (p / n).is_file()), None)
    if color is not None and (p / "depth.png").is_file():
        k_file = next((p / n for n in _INTRINSICS_FILES if (p / n).is_file()), None)
        if k_file is None:
            raise DatasetError(
                f"{p}: has {color.name} and depth.png but no intrinsics; add one of "
                f"{', '.join(_INTRINSICS_FILES)}."
            )
        if k_file.suffix == ".mat":
            return import_rgbd_frame(
                color, p / "depth.png", meta_mat=k_file, depth_trunc_m=depth_trunc_m
            )
        return import_rgbd_frame(color, p / "depth.png", K=k_file, depth_trunc_m=depth_trunc_m)
    raise DatasetError(
        f"{p}: not a recognised data set. Looked for {INDEX_FILE} (GraspSplats data set), "
        "frame-NNNNNN.pose.txt (7-Scenes sequence), or color.png/color.jpg + depth.png + "
        f"intrinsics ({', '.join(_INTRINSICS_FILES)}) (single RGB-D frame)."
    )


# --- helpers ----------------------------------------------------------------------------


def _units_to_metres(
    units: np.ndarray,
    depth_scale: float,
    invalid: tuple[int, ...],
    depth_trunc_m: float | None,
) -> np.ndarray:
    depth = (units.astype(np.float64) * depth_scale).astype(np.float32)
    for v in invalid:
        depth[units == v] = 0.0
    if depth_trunc_m is not None:
        depth[depth > depth_trunc_m] = 0.0
    return depth


def _load_matrix_text(path: Path, n: int) -> np.ndarray:
    if not path.is_file():
        raise DatasetError(f"{path}: file missing.")
    values = _load_matrix_text_any(path)
    if values.size != n:
        raise DatasetError(f"{path}: holds {values.size} numbers, expected {n}.")
    return values


def _read_intrinsics_file(path: Path) -> tuple[np.ndarray, float | None]:
    """``(K, depth_scale or None)`` from a .mat / .json / .txt intrinsics file."""
    if not path.is_file():
        raise DatasetError(f"{path}: intrinsics file missing.")
    suffix = path.suffix.lower()
    if suffix == ".mat":
        return _read_meta_mat(path)
    if suffix == ".json":
        return _read_intrinsics_json(path)
    values = _load_matrix_text_any(path)
    if values.size == 9:
        return check_intrinsics(values.reshape(3, 3), str(path)), None
    if values.size == 4:
        return check_intrinsics(_K_from(*values), str(path)), None
    raise DatasetError(
        f"{path}: holds {values.size} numbers; expected 9 (3x3 K) or 4 (fx fy cx cy)."
    )


def _load_matrix_text_any(path: Path) -> np.ndarray:
    try:
        return np.loadtxt(path, dtype=np.float64, ndmin=1).ravel()
    except ValueError as e:
        raise DatasetError(f"{path}: not a whitespace-separated number matrix ({e}).") from None


def _read_meta_mat(path: Path) -> tuple[np.ndarray, float | None]:
    import scipy.io  # only this importer needs it

    try:
        mat = scipy.io.loadmat(str(path))
    except Exception as e:  # scipy raises several unrelated types for a bad file
        raise DatasetError(f"{path}: not a readable MATLAB .mat file ({e}).") from None
    if "intrinsic_matrix" not in mat:
        raise DatasetError(
            f"{path}: has no 'intrinsic_matrix' (keys: "
            f"{sorted(k for k in mat if not k.startswith('__'))}). Expected a GraspNet meta.mat."
        )
    K = check_intrinsics(mat["intrinsic_matrix"], str(path))
    scale = None
    if "factor_depth" in mat:
        factor = float(np.asarray(mat["factor_depth"]).ravel()[0])
        if not factor > 0:
            raise DatasetError(f"{path}: factor_depth is {factor}; it must be > 0 units/metre.")
        scale = 1.0 / factor
    return K, scale


def _read_intrinsics_json(path: Path) -> tuple[np.ndarray, float | None]:
    try:
        raw: Any = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: invalid JSON ({e}).") from None
    hint = (
        'Use {"K": [[fx,0,cx],[0,fy,cy],[0,0,1]]} or {"fx":..,"fy":..,"cx":..,"cy":..}, '
        'optionally with "depth_scale" (m per unit).'
    )
    scale = None
    if isinstance(raw, dict):
        if "depth_scale" in raw:
            scale = check_depth_scale(raw["depth_scale"], str(path))
        for key in ("K", "intrinsic_matrix", "camera_matrix"):
            if key in raw:
                return check_intrinsics(raw[key], str(path)), scale
        if all(k in raw for k in ("fx", "fy", "cx", "cy")):
            try:
                vals = [float(raw[k]) for k in ("fx", "fy", "cx", "cy")]
            except (TypeError, ValueError):
                raise DatasetError(f"{path}: fx/fy/cx/cy must be numbers. {hint}") from None
            return check_intrinsics(_K_from(*vals), str(path)), scale
        raise DatasetError(f"{path}: no intrinsics found. {hint}")
    if isinstance(raw, list):
        return check_intrinsics(raw, str(path)), None
    raise DatasetError(f"{path}: no intrinsics found. {hint}")


def _K_from(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
