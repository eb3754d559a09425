"""Ground truth on simulated scenes: each Gaussian's majority object and part label.

Labels are voted from the simulator's label images at build time (stored in the scene's
metadata) and score a query against the truth (:func:`selection_iou`); the product reads
them too: ``graspsplats query`` reports the IoU, ``graspsplats grasp --gt-part`` picks a
part by its true name.
"""

from __future__ import annotations

import base64
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from robot_io.frame import Frame
from splat.features.lift import visible_pixels
from splat.query import Selection
from splat.scene import GaussianScene


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Per-Gaussian majority labels: ids into the name tuples, -1 = never observed."""

    object_names: tuple[str, ...]
    part_names: tuple[str, ...]
    object_ids: np.ndarray  # [N] int16
    part_ids: np.ndarray  # [N] int16

    def object_mask(self, name: str) -> np.ndarray | None:  # [N] bool, None if unknown name
        if name not in self.object_names:
            return None
        return self.object_ids == self.object_names.index(name)

    def part_mask(self, name: str) -> np.ndarray | None:  # "mug/handle"
        if name not in self.part_names:
            return None
        return self.part_ids == self.part_names.index(name)

    @property
    def known(self) -> np.ndarray:  # [N] bool
        return self.object_ids >= 0

    def to_metadata(self) -> dict[str, Any]:
        def pack(a: np.ndarray) -> str:
            return base64.b64encode(a.astype("<i2").tobytes()).decode("ascii")

        return {
            "encoding": "base64 little-endian int16, -1 = unobserved",
            "gaussians": len(self.object_ids),
            "object_names": list(self.object_names),
            "part_names": list(self.part_names),
            "object": pack(self.object_ids),
            "part": pack(self.part_ids),
        }

    @staticmethod
    def from_metadata(meta: dict[str, Any]) -> GroundTruth:
        def unpack(s: str) -> np.ndarray:
            return np.frombuffer(base64.b64decode(s), dtype="<i2").astype(np.int16)

        return GroundTruth(
            tuple(meta["object_names"]),
            tuple(meta["part_names"]),
            unpack(meta["object"]),
            unpack(meta["part"]),
        )


def label_names(frames: Sequence[Frame]) -> tuple[list[str], list[str]]:
    """The object and part names the labelled ``frames`` use, in order of first sight
    (without each frame's background entry 0); frames without labels are passed over."""
    obj_names: list[str] = []
    part_names: list[str] = []
    for f in frames:
        if f.labels is None:
            continue
        for nm in f.labels.object_names[1:]:
            if nm not in obj_names:
                obj_names.append(nm)
        for nm in f.labels.part_names[1:]:
            if nm not in part_names:
                part_names.append(nm)
    return obj_names, part_names


def label_gaussians(
    means: torch.Tensor | np.ndarray,  # [N,3] world
    frames: Sequence[Frame],
    tolerance_m: float = 0.015,
) -> GroundTruth | None:
    """Majority object and part label of each Gaussian over the labelled ``frames``: a
    Gaussian votes in a view when its centre projects inside the image and its depth is
    within ``tolerance_m`` of the sensor depth there (visible, not occluded).
    None when no frame has labels."""
    frames = [f for f in frames if f.labels is not None]
    if not frames:
        return None
    p = np.asarray(torch.as_tensor(means).detach().cpu().numpy(), dtype=np.float64)
    n = len(p)
    obj_names, part_names = label_names(frames)
    ov = np.zeros((n, max(len(obj_names), 1)), np.int32)
    pv = np.zeros((n, max(len(part_names), 1)), np.int32)
    for f in frames:
        L = f.labels
        i, uv = visible_pixels(p, f, tolerance_m)
        u, v = uv[:, 0], uv[:, 1]
        o_map = np.array([-1] + [obj_names.index(x) for x in L.object_names[1:]])
        p_map = np.array([-1] + [part_names.index(x) for x in L.part_names[1:]])
        oid = o_map[L.object_ids[v, u]]
        pid = p_map[L.part_ids[v, u]]
        np.add.at(ov, (i[oid >= 0], oid[oid >= 0]), 1)
        np.add.at(pv, (i[pid >= 0], pid[pid >= 0]), 1)
    oid = np.where(ov.sum(1) > 0, ov.argmax(1), -1).astype(np.int16)
    pid = np.where(pv.sum(1) > 0, pv.argmax(1), -1).astype(np.int16)
    return GroundTruth(tuple(obj_names), tuple(part_names), oid, pid)


def scene_ground_truth(scene: GaussianScene) -> GroundTruth | None:
    """The per-Gaussian labels stored at build time, or None (none, or stale: N changed)."""
    meta = scene.metadata.get("gt_labels")
    if not meta or int(meta.get("gaussians", -1)) != len(scene):
        return None
    return GroundTruth.from_metadata(meta)


def selection_iou(selection: Selection, truth: np.ndarray, known: np.ndarray) -> float | None:
    """3-D IoU of a selection against a ground-truth mask [N], over observed Gaussians; None
    when neither holds an observed Gaussian (nothing to score: a scene whose Gaussians
    missed the target, as random initialisation does, is not a perfect 1.0)."""
    sel = selection.mask(len(truth)).numpy() & known
    gt = truth & known
    union = int((sel | gt).sum())
    return float((sel & gt).sum()) / union if union else None
