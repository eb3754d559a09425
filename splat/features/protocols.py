"""The contracts of the features stage: a per-view feature source and its text encoder.

A :class:`FeatureSource` turns one posed frame into :class:`ReferenceFeatures`: an
object-level and a part-level feature map at a coarse (CLIP-patch-like) resolution, each
with a valid mask. Its :class:`TextEncoder` maps strings into the same space, so that a
query can compare decoded Gaussian features with words. Both return *unit* vectors (the
maps may be averages of unit vectors: the cosine loss does not care about their norm).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from robot_io.frame import Frame


@dataclass(frozen=True, eq=False)
class ReferenceFeatures:
    """Feature maps of one view at a coarse resolution ``h x w`` (covering the whole image).

    ``*_valid`` marks pixels that carry a feature; the distillation loss ignores the rest.
    """

    object_map: torch.Tensor  # [h,w,C] float32 (or float16 when cached)
    object_valid: torch.Tensor  # [h,w] bool
    part_map: torch.Tensor  # [h,w,C]
    part_valid: torch.Tensor  # [h,w] bool

    def __post_init__(self) -> None:
        h, w, c = self.object_map.shape
        if self.part_map.shape != (h, w, c):
            raise ValueError(
                f"ReferenceFeatures: part_map {tuple(self.part_map.shape)} must match "
                f"object_map {(h, w, c)}"
            )
        for name in ("object_valid", "part_valid"):
            m = getattr(self, name)
            if m.shape != (h, w) or m.dtype != torch.bool:
                raise ValueError(
                    f"ReferenceFeatures: {name} must be bool [{h},{w}], "
                    f"got {m.dtype} {tuple(m.shape)}"
                )

    @property
    def dim(self) -> int:
        return int(self.object_map.shape[-1])

    @property
    def size(self) -> tuple[int, int]:
        """(h, w) of the maps."""
        return int(self.object_map.shape[0]), int(self.object_map.shape[1])

    def to_numpy(self) -> dict[str, np.ndarray]:
        """Arrays for ``np.savez`` (features as float16: halves the cache, ~1e-3 error)."""
        return {
            "object_map": self.object_map.to(torch.float16).cpu().numpy(),
            "object_valid": self.object_valid.cpu().numpy(),
            "part_map": self.part_map.to(torch.float16).cpu().numpy(),
            "part_valid": self.part_valid.cpu().numpy(),
        }

    @staticmethod
    def from_numpy(arrays: dict[str, np.ndarray]) -> ReferenceFeatures:
        return ReferenceFeatures(
            object_map=torch.from_numpy(np.asarray(arrays["object_map"])).float(),
            object_valid=torch.from_numpy(np.asarray(arrays["object_valid"]).astype(bool)),
            part_map=torch.from_numpy(np.asarray(arrays["part_map"])).float(),
            part_valid=torch.from_numpy(np.asarray(arrays["part_valid"]).astype(bool)),
        )


@runtime_checkable
class TextEncoder(Protocol):
    """Strings -> unit vectors in the feature space of the matching :class:`FeatureSource`."""

    name: str  # human-readable, e.g. "all-MiniLM-L6-v2"
    dim: int  # C

    def encode(self, texts: list[str]) -> torch.Tensor:  # -> [n,C] float32, unit rows
        ...


@runtime_checkable
class FeatureSource(Protocol):
    """Per-view reference features (object and part level)."""

    name: str  # what it is, shown in CLI / UI / reports
    dim: int  # C

    def cache_key(self) -> str:
        """Everything about the backend that changes its output (model, weights, config)."""
        ...

    def text_encoder(self) -> TextEncoder:
        """The encoder whose vectors live in this source's feature space."""
        ...

    def compute(self, frame: Frame) -> ReferenceFeatures:
        """The reference features of one frame."""
        ...
