"""The point-based baseline: reference features lifted to back-projected depth points, fused
in voxels, with no optimisation (what point-based methods such as ConceptGraphs / F3RM-style
point fusion do), queried exactly like the Gaussians.

Lifting: every ``stride``-th depth pixel of every frame is back-projected to the world; its
object and part features are the frame's coarse reference maps sampled bilinearly at the
pixel (the upsampling a point-based method does; a point whose bilinear weight on valid
cells is below ``min_valid_weight`` carries no feature). Points are fused in ``voxel_m``
cubes: position = mean, features = mean of the valid pixel features (unit-normalised).
Ground truth (simulated frames) is the majority of the pixels' object / part labels per
voxel, background pixels not voting, as :func:`splat.ground_truth.label_gaussians` does for
Gaussians, so :func:`splat.ground_truth.selection_iou` scores both the same way.

Query (:class:`PointQuery`): cosine to the positive text and the negatives, softmax with the
same temperature, the same τ, the same similarity floor and the same DBSCAN outlier
removal as :class:`splat.query.SceneQuery`; only the per-element features differ (fused
pixel features here, decoded latents there).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Frame
from robot_io.geometry import backproject, median_spacing
from robot_io.progress import ProgressFn, no_progress
from splat.features.lift import sample_map_bilinear
from splat.features.protocols import FeatureSource, TextEncoder
from splat.ground_truth import GroundTruth, label_names
from splat.query import (
    MIN_SIMILARITY,
    QueryConfig,
    Selection,
    dbscan_keep,
    relevancy,
)


@dataclass(frozen=True)
class PointBaselineConfig:
    """Configuration of :func:`lift_point_features`."""

    stride: int = 4
    """Pixel stride of the back-projection (the Gaussians' ``SplatConfig.init_stride``)."""
    voxel_m: float = 0.005
    """Fusion voxel edge [m]."""
    depth_min_m: float = 0.05
    """Nearer depth pixels are ignored [m] (``SplatConfig.depth_min_m``)."""
    depth_max_m: float = 8.0
    """Farther depth pixels are ignored [m] (``SplatConfig.depth_max_m``)."""
    min_valid_weight: float = 0.5
    """A pixel carries a feature when at least this share of its bilinear weight falls on
    valid reference cells."""

    def __post_init__(self) -> None:
        if self.stride < 1 or self.voxel_m <= 0 or not 0 < self.min_valid_weight <= 1:
            raise ValueError(f"PointBaselineConfig: invalid values {self}")
        if not 0 <= self.depth_min_m < self.depth_max_m:
            raise ValueError(
                f"PointBaselineConfig: need 0 <= depth_min_m < depth_max_m, got "
                f"{self.depth_min_m}, {self.depth_max_m}"
            )


@dataclass(frozen=True, eq=False)
class PointFeatures:
    """Fused feature points. Zero feature rows = no valid feature reached the voxel."""

    points: np.ndarray  # [P,3] world [m]
    object_features: torch.Tensor  # [P,C] unit rows (or zero)
    part_features: torch.Tensor  # [P,C] unit rows (or zero)
    truth: GroundTruth | None  # per-point majority labels, None without labelled frames
    backend: str  # the feature backend ("sim", "maskclip"): selects the similarity floor
    seconds: float = 0.0  # wall time of the lifting [s]

    def __len__(self) -> int:
        return len(self.points)


def lift_point_features(
    frames: Sequence[Frame],
    source: FeatureSource,
    config: PointBaselineConfig = PointBaselineConfig(),
    progress: ProgressFn = no_progress,
) -> PointFeatures:
    """Back-project, attach reference features, fuse in voxels (module docstring)."""
    t0 = time.perf_counter()
    frames = list(frames)
    if not frames:
        raise ValueError("lift_point_features: no frames")
    # Pass 1: points, their pixels and voxels (positions only: cheap).
    per_frame = []
    for f in frames:
        p, uv = backproject(f.depth, f.K, f.T_world_cam, config.stride)
        z = f.depth[uv[:, 1], uv[:, 0]]
        ok = (z >= config.depth_min_m) & (z <= config.depth_max_m)
        per_frame.append((p[ok], uv[ok]))
    allp = np.concatenate([p for p, _ in per_frame]) if per_frame else np.zeros((0, 3))
    if len(allp) == 0:
        raise ValueError("lift_point_features: no valid depth pixel in any frame")
    keys = np.floor(allp / config.voxel_m).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    n_vox = int(inverse.max()) + 1
    counts = np.bincount(inverse, minlength=n_vox).astype(np.float64)
    points = np.zeros((n_vox, 3))
    np.add.at(points, inverse, allp)
    points /= counts[:, None]
    # Pass 2: features and labels, frame by frame, accumulated per voxel.
    obj_acc = part_acc = None
    obj_names, part_names = label_names(frames)
    labelled = bool(obj_names)
    ov = np.zeros((n_vox, max(len(obj_names), 1)), np.int32)
    pv = np.zeros((n_vox, max(len(part_names), 1)), np.int32)
    start = 0
    for k, (f, (_, uv)) in enumerate(zip(frames, per_frame, strict=True)):
        vox = torch.from_numpy(inverse[start : start + len(uv)])
        start += len(uv)
        ref = source.compute(f)
        if obj_acc is None:
            obj_acc = torch.zeros(n_vox, ref.dim)
            part_acc = torch.zeros(n_vox, ref.dim)
        for acc, fmap, valid in (
            (obj_acc, ref.object_map, ref.object_valid),
            (part_acc, ref.part_map, ref.part_valid),
        ):
            feats, w = sample_map_bilinear(fmap, valid, uv, (f.height, f.width))
            good = w >= config.min_valid_weight
            acc.index_add_(0, vox[good], F.normalize(feats[good], dim=-1))
        if labelled and f.labels is not None:
            L = f.labels
            o_map = np.array([-1] + [obj_names.index(x) for x in L.object_names[1:]])
            p_map = np.array([-1] + [part_names.index(x) for x in L.part_names[1:]])
            oid = o_map[L.object_ids[uv[:, 1], uv[:, 0]]]
            pid = p_map[L.part_ids[uv[:, 1], uv[:, 0]]]
            v = vox.numpy()
            np.add.at(ov, (v[oid >= 0], oid[oid >= 0]), 1)
            np.add.at(pv, (v[pid >= 0], pid[pid >= 0]), 1)
        progress("lift", k + 1, len(frames))
    truth = None
    if labelled:
        truth = GroundTruth(
            tuple(obj_names),
            tuple(part_names),
            np.where(ov.sum(1) > 0, ov.argmax(1), -1).astype(np.int16),
            np.where(pv.sum(1) > 0, pv.argmax(1), -1).astype(np.int16),
        )
    meta = getattr(source, "metadata", None)
    backend = (meta() if callable(meta) else {}).get("backend", "sim")
    return PointFeatures(
        points=points,
        object_features=F.normalize(obj_acc, dim=-1),
        part_features=F.normalize(part_acc, dim=-1),
        truth=truth,
        backend=backend,
        seconds=time.perf_counter() - t0,
    )


class PointQuery:
    """Object / part queries on :class:`PointFeatures`, the same rules as ``SceneQuery``."""

    def __init__(
        self, cloud: PointFeatures, encoder: TextEncoder, config: QueryConfig = QueryConfig()
    ) -> None:
        if cloud.object_features.shape[1] != encoder.dim:
            raise ValueError(
                f"PointQuery: the points carry {cloud.object_features.shape[1]}-d features but "
                f"the text encoder {encoder.name} gives {encoder.dim}-d vectors"
            )
        self.cloud = cloud
        self.encoder = encoder
        self.config = config
        floors = MIN_SIMILARITY.get(cloud.backend, (-1.0, -1.0))
        self.floors = {
            "object": floors[0] if config.min_similarity is None else config.min_similarity,
            "part": floors[1] if config.part_min_similarity is None else config.part_min_similarity,
        }
        self._spacing: float | None = None

    def _texts(self, text: str, negatives: Sequence[str]) -> torch.Tensor:  # [T,C]
        key = [text, *self.config.negatives, *negatives]
        return F.normalize(self.encoder.encode(key).float(), dim=-1)

    def spacing(self) -> float:
        if self._spacing is None:
            self._spacing = median_spacing(self.cloud.points)
        return self._spacing

    @torch.no_grad()
    def _select(self, text, negatives, head, candidates, threshold, eps, min_samples) -> Selection:
        t0 = time.perf_counter()
        text = " ".join(str(text).split())
        if not text:
            raise ValueError(f"PointQuery: empty {head} text")
        feats = self.cloud.object_features if head == "object" else self.cloud.part_features
        idx = torch.arange(len(self.cloud)) if candidates is None else candidates.cpu()
        if len(idx) == 0:
            return Selection.nothing(f"no {head} candidates to search for {text!r}", text, head)
        cos = feats[idx] @ self._texts(text, negatives).T  # [M,T]
        p = relevancy(cos, self.config.temperature)
        floor = self.floors[head]
        keep = (p > threshold) & (cos[:, 0] >= floor)
        if not bool(keep.any()):
            return Selection.nothing(
                f"no point matches {text!r} (best score {float(p.max()):.2f}, best cosine "
                f"{float(cos[:, 0].max()):.2f}, floor {self.floors[head]:.2f})",
                text,
                head,
                seconds=time.perf_counter() - t0,
            )
        sel, score = idx[keep], p[keep]
        eps = max(eps, self.config.eps_spacing * self.spacing())
        ms = max(1, min(min_samples, len(sel) // 3))
        pts = self.cloud.points[sel.numpy()]
        margin = (cos[:, 0][keep] - floor).clamp(min=0).numpy()
        ok = torch.from_numpy(dbscan_keep(pts, eps, ms, self.config.keep, margin))
        if not bool(ok.any()):
            return Selection.nothing(
                f"{int(keep.sum())} point(s) scored above τ={threshold} for {text!r} but DBSCAN "
                "found no cluster",
                text,
                head,
            )
        return Selection(
            sel[ok],
            score[ok].float(),
            None,
            text,
            head,
            time.perf_counter() - t0,
            {"candidates": len(idx), "above_threshold": int(keep.sum()), "eps_m": eps},
        )

    def object(self, text: str, negatives: Sequence[str] = ()) -> Selection:
        c = self.config
        return self._select(
            text,
            negatives,
            "object",
            None,
            c.object_threshold,
            c.object_eps_m,
            c.object_min_samples,
        )

    def part(self, text: str, within: Selection, negatives: Sequence[str] = ()) -> Selection:
        c = self.config
        if within.empty:
            why = f"no part {text!r}: the object selection is empty"
            return Selection.nothing(why, text, "part")
        return self._select(
            text,
            negatives,
            "part",
            within.indices,
            c.part_threshold,
            c.part_eps_m,
            c.part_min_samples,
        )
