"""Checks shared by the data-set loader, the importers and ``save_dataset``.

Every check raises :class:`DatasetError` with a message of the form
``"<where>: <what is wrong>. <what to do>"`` so that a user can fix the input without
reading this code.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np

from robot_io.frame import Frame

# Orthonormality tolerance of a pose's rotation. Real trajectories stored as text with
# float32 history (7-Scenes: |RᵀR − I| up to 2e-4) must pass; a genuinely wrong matrix
# (scaled, sheared, transposed with translation) is off by far more than this.
ROTATION_ATOL = 1e-3

# A scene whose median valid depth is outside this range almost certainly has the wrong
# depth scale (e.g. millimetres read as metres puts a table at 800 m).
MAX_MEDIAN_DEPTH_M = 20.0
MIN_MEDIAN_DEPTH_M = 0.01


class DatasetError(ValueError):
    """A data set (or a frame about to be saved) is malformed; the message says how."""


class DatasetExistsError(DatasetError, FileExistsError):
    """``save_dataset`` would overwrite an existing data set."""


def is_number(value: object) -> bool:
    """A real number (int, float, numpy scalar); ``bool`` and strings are not numbers."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _first_non_number(value: object) -> tuple[object] | None:
    """``(leaf,)`` for the first leaf of a nested list/array that is not a number, else None."""
    if isinstance(value, (list, tuple)):
        for v in value:
            bad = _first_non_number(v)
            if bad is not None:
                return bad
        return None
    if is_number(value):
        return None
    if isinstance(value, (str, bytes, dict, bool, np.bool_)) or value is None:
        return (value,)
    try:
        arr = np.asarray(value)
    except Exception:  # an object numpy cannot even wrap
        return (value,)
    if arr.dtype.kind in "iuf":
        return None
    if arr.dtype.kind == "O" and arr.ndim > 0:
        return _first_non_number(arr.ravel().tolist())
    return (value,)


def check_numbers(value: object, where: str, name: str, hint: str = "") -> None:
    """Every entry of ``value`` (a number or a nested list/array) is a real number.

    ``numpy`` would turn ``"1.5"`` or ``true`` into numbers silently; a file that holds them
    is malformed and is refused here, naming the field.
    """
    bad = _first_non_number(value)
    if bad is not None:
        leaf = bad[0]
        raise DatasetError(
            f"{where}: {name} holds {leaf!r} ({type(leaf).__name__}), not a number."
            + (f" {hint}" if hint else "")
        )


def check_intrinsics(K: object, where: str) -> np.ndarray:
    """``K`` as a finite float64 [3, 3] pinhole matrix with positive focal lengths."""
    check_numbers(K, where, "K", "Give K as [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in numbers.")
    try:
        K = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(
            f"{where}: K is not a numeric matrix. Give K as a 3x3 list of numbers "
            "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."
        ) from None
    if K.shape != (3, 3):
        raise DatasetError(
            f"{where}: K has shape {list(K.shape)}, expected 3x3. Give K as "
            "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."
        )
    if not np.all(np.isfinite(K)):
        raise DatasetError(f"{where}: K contains NaN or infinity. Re-export the camera intrinsics.")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetError(
            f"{where}: K has non-positive focal length (fx={K[0, 0]}, fy={K[1, 1]}). "
            "fx and fy are in pixels and must be > 0."
        )
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise DatasetError(
            f"{where}: the last row of K is {K[2].tolist()}, expected [0, 0, 1]. "
            "Give a pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."
        )
    return K


def check_pose(T: object, where: str, name: str = "T_world_cam") -> np.ndarray:
    """``T`` as a finite float64 [4, 4] rigid transform; the message says which part fails."""
    hint = (
        f"Write {name} as a 4x4 camera-to-world matrix [R t; 0 0 0 1], R a rotation, t in metres."
    )
    check_numbers(T, where, name, hint)
    try:
        T = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: {name} is not a numeric matrix. {hint}") from None
    if T.shape != (4, 4):
        raise DatasetError(f"{where}: {name} has shape {list(T.shape)}, expected 4x4. {hint}")
    if not np.all(np.isfinite(T)):
        raise DatasetError(
            f"{where}: {name} contains NaN or infinity (a lost tracking pose?). "
            "Drop this frame or fix its pose."
        )
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise DatasetError(
            f"{where}: {name} last row is {T[3].tolist()}, expected [0, 0, 0, 1]. {hint}"
        )
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > ROTATION_ATOL:
        raise DatasetError(
            f"{where}: {name} rotation is not orthonormal (max |RᵀR − I| = {err:.3g}, "
            f"tolerance {ROTATION_ATOL:g}); is it scaled, or a projection matrix? {hint}"
        )
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ROTATION_ATOL:
        raise DatasetError(
            f"{where}: {name} rotation has determinant {det:.4g}, expected +1 (a reflection: "
            f"left-handed axes or a flipped camera convention?). {hint}"
        )
    return T


def check_depth_scale(depth_scale: object, where: str) -> float:
    """``depth_scale`` (metres per stored depth unit) as a finite positive float.

    Only a number is one: ``"0.001"`` (a string) and ``true`` are refused, not converted.
    """
    s = float(depth_scale) if is_number(depth_scale) else math.nan  # type: ignore[arg-type]
    if not math.isfinite(s) or s <= 0:
        kind = "" if is_number(depth_scale) else f" (a {type(depth_scale).__name__})"
        raise DatasetError(
            f"{where}: depth_scale is {depth_scale!r}{kind}; it must be a positive number of "
            "metres per depth unit (0.001 for millimetre depth PNGs)."
        )
    return s


def suggest_depth_scale(median_m: float, depth_scale: float) -> float:
    """A likely right ``depth_scale`` for a set whose median depth is ``median_m`` [m]."""
    # Millimetre PNGs (Kinect, RealSense, GraspNet, 7-Scenes, TUM-ish) are by far the most
    # common, so suggest 0.001 whenever it gives a plausible scene; else the power-of-ten
    # rescale that puts the median nearest 1 m.
    median_units = median_m / depth_scale
    if MIN_MEDIAN_DEPTH_M <= median_units * 0.001 <= MAX_MEDIAN_DEPTH_M:
        return 0.001
    return depth_scale * 10.0 ** (-round(math.log10(median_m)))


def check_depth_plausible(
    medians_m: Sequence[float], depth_scale: float, where: str, n_frames: int
) -> None:
    """Reject a set whose depth is all invalid or whose median depth implies a wrong scale.

    ``medians_m`` holds the median valid depth [m] of each frame that has any valid depth.
    """
    if not medians_m:
        raise DatasetError(
            f"{where}: every one of the {n_frames} depth images is all invalid (0). "
            "Check that the depth files are the right ones and were written as 16-bit."
        )
    median_m = float(np.median(medians_m))
    if median_m > MAX_MEDIAN_DEPTH_M or median_m < MIN_MEDIAN_DEPTH_M:
        suggested = suggest_depth_scale(median_m, depth_scale)
        raise DatasetError(
            f"{where}: with depth_scale = {depth_scale:g} m/unit the median valid depth is "
            f"{median_m:.4g} m, which is not a tabletop scene (expected "
            f"{MIN_MEDIAN_DEPTH_M:g}-{MAX_MEDIAN_DEPTH_M:g} m). The depth scale is probably "
            f"wrong; try depth_scale = {suggested:g}."
        )


def valid_depth_median(depth_m: np.ndarray) -> float | None:
    """Median of the valid (finite, > 0) depths [m], or None when there are none."""
    ok = np.isfinite(depth_m) & (depth_m > 0)
    if not ok.any():
        return None
    return float(np.median(depth_m[ok]))


def check_frame(frame: Frame, where: str) -> None:
    """In-memory checks of one frame: array shapes/dtypes, intrinsics, pose, labels."""
    rgb, depth = np.asarray(frame.rgb), np.asarray(frame.depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise DatasetError(
            f"{where}: rgb has shape {list(rgb.shape)} and dtype {rgb.dtype}, expected "
            "[H, W, 3] uint8 (RGB order)."
        )
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise DatasetError(
            f"{where}: depth has shape {list(depth.shape)} and dtype {depth.dtype}, expected "
            "[H, W] float metres (0 = invalid)."
        )
    if depth.shape != rgb.shape[:2]:
        raise DatasetError(
            f"{where}: colour is {rgb.shape[1]}x{rgb.shape[0]} but depth is "
            f"{depth.shape[1]}x{depth.shape[0]} (width x height). Register/resize depth to "
            "the colour image first."
        )
    check_intrinsics(frame.K, where)
    check_pose(frame.T_world_cam, where)
    if not is_number(frame.stamp) or not math.isfinite(float(frame.stamp)):
        raise DatasetError(f"{where}: stamp is {frame.stamp!r}; give a finite time in seconds.")
    if frame.labels is not None:
        lab = frame.labels
        for kind, ids, names in (
            ("object", lab.object_ids, lab.object_names),
            ("part", lab.part_ids, lab.part_names),
        ):
            check_label_ids(np.asarray(ids), names, f"{where}: {kind} labels", rgb.shape[:2])


def check_label_ids(
    ids: np.ndarray, names: Sequence[str], where: str, shape: tuple[int, ...]
) -> None:
    """Label ids must be an integer image of ``shape`` with every id naming an entry."""
    if ids.shape != tuple(shape):
        raise DatasetError(
            f"{where}: label image is {list(ids.shape)}, expected {list(shape)} (the colour "
            "image size)."
        )
    if not np.issubdtype(ids.dtype, np.integer):
        raise DatasetError(f"{where}: label ids have dtype {ids.dtype}; they must be integers.")
    if ids.size == 0:
        return
    lo, hi = int(ids.min()), int(ids.max())
    if lo < 0 or hi >= len(names):
        raise DatasetError(
            f"{where}: label ids span {lo}..{hi} but only {len(names)} names are given "
            f"(ids 0..{len(names) - 1}). Add the missing names to label_names, or fix the ids."
        )
