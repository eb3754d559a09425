"""The scene's object list: each object on the table as a value, and the list's logic.

An object is listed when the operator picks an instance of a query, accepts a geometric
proposal, or when the simulator's ground truth names it at build time. It holds its
Gaussians (indices into the scene), ``T_world_obj``, when it was last verified and its
status. The object frame is set when it is listed: at the centroid of its Gaussians, axes
along the world's; a tracked rigid motion ``T`` makes it ``T @ T_world_obj``.

Saved beside the scene as ``objects.json`` (:data:`splat.scene_folder.OBJECTS_NAME`):
plain JSON, every field checked when read, every error naming the file. numpy only (no
torch), like the folder's file names.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

OBJECTS_FORMAT = "graspsplats-objects"
OBJECTS_VERSION = 1
STATUSES = ("at_rest", "tracked", "lost", "occluded", "moved", "removed")
SOURCES = ("query", "proposal", "truth")
# Ground-truth names that are the setting, not objects (robot_io.sim.world's fixed labels).
NOT_OBJECTS = frozenset({"background", "table", "robot"})
SAME_OBJECT_IOU = 0.5
"""Picking an object whose Gaussians overlap a listed one's by this IoU updates that entry:
the same mug queried twice (another threshold, after a refine) overlaps far more; two
separate objects never share Gaussians."""


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object of the scene (see the module docstring)."""

    id: str  # unique in its list: "mug-1"
    words: str  # what the operator typed ("mug"); "" for a clicked proposal
    indices: np.ndarray  # [M] int64 into the scene's Gaussians, sorted, unique
    T_world_obj: np.ndarray  # [4,4] float64 rigid
    verified_s: float | None = None  # Unix time its Gaussians last matched the world
    status: str = "at_rest"  # one of STATUSES
    source: str = "query"  # one of SOURCES

    def __post_init__(self) -> None:
        idx = np.unique(np.asarray(self.indices, dtype=np.int64).reshape(-1))
        T = np.array(self.T_world_obj, dtype=np.float64)
        if not self.id or not isinstance(self.id, str):
            raise ValueError(f"SceneObject: id must be a non-empty string, got {self.id!r}")
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"SceneObject {self.id}: T_world_obj must be a finite 4x4")
        if self.status not in STATUSES:
            raise ValueError(f"SceneObject {self.id}: status {self.status!r} not in {STATUSES}")
        if self.source not in SOURCES:
            raise ValueError(f"SceneObject {self.id}: source {self.source!r} not in {SOURCES}")
        if len(idx) and idx[0] < 0:
            raise ValueError(f"SceneObject {self.id}: negative Gaussian index {idx[0]}")
        idx.setflags(write=False)
        T.setflags(write=False)
        object.__setattr__(self, "indices", idx)
        object.__setattr__(self, "T_world_obj", T)

    def __len__(self) -> int:
        return len(self.indices)

    def summary(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "words": self.words,
            "count": len(self),
            "position_m": [round(float(v), 4) for v in self.T_world_obj[:3, 3]],
            "status": self.status,
            "verified_s": self.verified_s,
            "source": self.source,
        }


def _as_numpy(a: Any) -> np.ndarray:
    """A torch tensor (any device) or array-like as numpy, without importing torch."""
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def object_pose(means: Any, indices: np.ndarray) -> np.ndarray:  # [N,3], [M] -> [4,4]
    """The object frame when it is listed: its Gaussians' centroid, world axes."""
    T = np.eye(4)
    if len(indices):
        T[:3, 3] = _as_numpy(means)[indices].astype(np.float64).mean(0)
    return T


def _slug(words: str) -> str:
    s = re.sub(r"[^a-z0-9]+", "-", words.lower()).strip("-")
    return s or "object"


def _new_id(objects: Sequence[SceneObject], words: str) -> str:
    taken = {o.id for o in objects}
    k = 1
    while f"{_slug(words)}-{k}" in taken:
        k += 1
    return f"{_slug(words)}-{k}"


def _iou(a: np.ndarray, b: np.ndarray) -> float:  # sorted unique index arrays
    inter = len(np.intersect1d(a, b, assume_unique=True))
    union = len(a) + len(b) - inter
    return inter / union if union else 0.0


def listed(
    objects: Sequence[SceneObject],
    indices: Any,  # [M] int: the picked Gaussians (torch or numpy)
    words: str,
    means: Any,  # [N,3] the scene's Gaussian centres (torch or numpy)
    source: str = "query",
    now_s: float | None = None,
) -> tuple[SceneObject, ...]:
    """``objects`` with the picked Gaussians listed: an entry they overlap by
    :data:`SAME_OBJECT_IOU` is replaced (its id kept), else a new one is appended."""
    idx = np.unique(_as_numpy(indices).astype(np.int64).reshape(-1))
    if len(idx) == 0:
        raise ValueError("listed: an object needs at least one Gaussian")
    now = time.time() if now_s is None else now_s
    words = " ".join(str(words).split())
    T = object_pose(means, idx)
    for i, o in enumerate(objects):
        if _iou(o.indices, idx) >= SAME_OBJECT_IOU:
            new = replace(
                o,
                words=words or o.words,
                indices=idx,
                T_world_obj=T,
                verified_s=now,
                status="at_rest",
                source=source,
            )
            return (*objects[:i], new, *objects[i + 1 :])
    new = SceneObject(_new_id(objects, words), words, idx, T, now, "at_rest", source)
    return (*objects, new)


def truth_objects(
    object_names: Sequence[str],
    object_ids: np.ndarray,  # [N] int: index into object_names, -1 = unobserved
    means: Any,  # [N,3]
    now_s: float | None = None,
) -> tuple[SceneObject, ...]:
    """One entry per object the simulator's labels name (not the table, robot or
    background), on the Gaussians labelled with it; names no Gaussian carries are left out."""
    out: tuple[SceneObject, ...] = ()
    ids = np.asarray(object_ids)
    for k, name in enumerate(object_names):
        idx = np.nonzero(ids == k)[0]
        if name in NOT_OBJECTS or len(idx) == 0:
            continue
        out = listed(out, idx, name, means, "truth", now_s)
    return out


# --- objects.json ---------------------------------------------------------------------------


def objects_to_json(objects: Sequence[SceneObject], gaussians: int) -> bytes:
    """The ``objects.json`` bytes of a list on a scene of ``gaussians`` Gaussians; refused
    when an index is past the scene (the list is stale: it could never be read back)."""
    for o in objects:
        if len(o) and int(o.indices[-1]) >= gaussians:
            raise ValueError(
                f"save_scene: object {o.id} names Gaussian {int(o.indices[-1])} but the scene "
                f"has {gaussians}; query it again"
            )
    data = {
        "format": OBJECTS_FORMAT,
        "version": OBJECTS_VERSION,
        "gaussians": gaussians,
        "objects": [
            {
                "id": o.id,
                "words": o.words,
                "source": o.source,
                "status": o.status,
                "verified_s": o.verified_s,
                "T_world_obj": o.T_world_obj.tolist(),
                "indices": o.indices.tolist(),
            }
            for o in objects
        ],
    }
    return json.dumps(data).encode()


def objects_from_json(data: Any, where: Path, gaussians: int) -> tuple[SceneObject, ...]:
    """The list a parsed ``objects.json`` holds, for a scene of ``gaussians`` Gaussians;
    ValueError naming ``where`` and the field for anything malformed."""
    if not isinstance(data, dict) or data.get("format") != OBJECTS_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"{where}: format {got!r}, expected {OBJECTS_FORMAT!r}")
    version = data.get("version")
    if type(version) is not int or not 1 <= version <= OBJECTS_VERSION:
        raise ValueError(f"{where}: version {version!r}: this code reads 1..{OBJECTS_VERSION}")
    if data.get("gaussians") != gaussians:
        raise ValueError(
            f"{where}: written for {data.get('gaussians')!r} Gaussians but the scene has "
            f"{gaussians}: the files are from different builds"
        )
    items = data.get("objects")
    if not isinstance(items, list):
        raise ValueError(f"{where}: objects must be a list")
    out: list[SceneObject] = []
    for i, d in enumerate(items):
        at = f"{where}: objects[{i}]"
        if not isinstance(d, dict):
            raise ValueError(f"{at} must be an object")
        missing = {"id", "words", "indices", "T_world_obj", "status"} - set(d)
        if missing:
            raise ValueError(f"{at}: missing {sorted(missing)}")
        idx = d["indices"]
        if not isinstance(idx, list) or not all(type(v) is int for v in idx):
            raise ValueError(f"{at}: indices must be a list of integers")
        if any(not 0 <= v < gaussians for v in idx):
            raise ValueError(f"{at}: an index is outside 0..{gaussians - 1}")
        T = d["T_world_obj"]
        ok = (
            isinstance(T, list)
            and len(T) == 4
            and all(isinstance(r, list) and len(r) == 4 for r in T)
            and all(type(v) in (int, float) and math.isfinite(v) for r in T for v in r)
        )
        if not ok:
            raise ValueError(f"{at}: T_world_obj must be 4 rows of 4 finite numbers")
        v = d.get("verified_s")
        if v is not None and (type(v) not in (int, float) or not math.isfinite(v)):
            raise ValueError(f"{at}: verified_s must be a number or null, got {v!r}")
        if not isinstance(d["words"], str) or not isinstance(d["id"], str):
            raise ValueError(f"{at}: id and words must be strings")
        if any(o.id == d["id"] for o in out):
            raise ValueError(f"{at}: id {d['id']!r} is listed twice")
        try:
            out.append(
                SceneObject(
                    d["id"],
                    d["words"],
                    np.asarray(idx, dtype=np.int64),
                    np.asarray(T, dtype=np.float64),
                    None if v is None else float(v),
                    d["status"],
                    d.get("source", "query"),
                )
            )
        except ValueError as e:
            raise ValueError(f"{at}: {e}") from None
    return tuple(out)
