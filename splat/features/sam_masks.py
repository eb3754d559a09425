"""Class-agnostic masks and boxes from a SAM-family automatic mask generator.

The feature source only needs :class:`MaskGenerator`: image -> list of :class:`Mask`.
Backends are imported lazily: MobileSAM (package ``mobile_sam``) or SAM (package
``segment_anything``), both exposing ``SamAutomaticMaskGenerator``. Neither is a dependency;
:func:`load_mask_generator` says what to install and which checkpoint file is missing.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

# (python package, model-registry key, usual checkpoint name, where to get it)
SAM_BACKENDS = {
    "mobile_sam": (
        "mobile_sam", "vit_t", "mobile_sam.pt",
        "pip install git+https://github.com/ChaoningZhang/MobileSAM ; checkpoint from "
        "https://github.com/ChaoningZhang/MobileSAM/raw/master/weights/mobile_sam.pt",
    ),
    "sam_vit_b": (
        "segment_anything", "vit_b", "sam_vit_b_01ec64.pth",
        "pip install segment-anything ; checkpoint from "
        "https://dl.fbaipublicfiles.com/segment_anything/sam_vit_b_01ec64.pth",
    ),
    "sam_vit_h": (
        "segment_anything", "vit_h", "sam_vit_h_4b8939.pth",
        "pip install segment-anything ; checkpoint from "
        "https://dl.fbaipublicfiles.com/segment_anything/sam_vit_h_4b8939.pth",
    ),
}  # fmt: skip


@dataclass(frozen=True, eq=False)
class Mask:
    """One class-agnostic region: a full-resolution mask and its box in pixels."""

    segmentation: np.ndarray  # [H,W] bool
    bbox: tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), pixels

    @staticmethod
    def from_segmentation(seg: np.ndarray) -> Mask:
        ys, xs = np.nonzero(seg)
        if len(xs) == 0:
            return Mask(seg.astype(bool), (0, 0, 0, 0))
        box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        return Mask(seg.astype(bool), box)


@runtime_checkable
class MaskGenerator(Protocol):
    """rgb [H,W,3] uint8 -> masks (any order, may overlap)."""

    name: str

    def generate(self, rgb: np.ndarray) -> list[Mask]: ...


class SamAutomatic:
    """A ``SamAutomaticMaskGenerator`` (MobileSAM or SAM) behind :class:`MaskGenerator`."""

    def __init__(self, generator: object, name: str) -> None:
        self._gen = generator
        self.name = name

    def generate(self, rgb: np.ndarray) -> list[Mask]:
        out = []
        for m in self._gen.generate(np.ascontiguousarray(rgb)):  # type: ignore[attr-defined]
            x, y, w, h = (round(float(v)) for v in m["bbox"])  # SAM boxes are XYWH
            out.append(Mask(np.asarray(m["segmentation"], bool), (x, y, x + w, y + h)))
        return out


def load_mask_generator(
    backend: str = "mobile_sam", checkpoint: str | Path | None = None, device: str = "cpu"
) -> MaskGenerator:
    """A SAM-family automatic mask generator; RuntimeError naming what is missing."""
    if backend not in SAM_BACKENDS:
        raise ValueError(f"unknown mask generator {backend!r}; use one of {list(SAM_BACKENDS)}")
    package, key, filename, how = SAM_BACKENDS[backend]
    try:
        mod = importlib.import_module(package)
    except ImportError as e:
        raise RuntimeError(f"mask generator {backend}: package {package!r} missing: {how}") from e
    ckpt = Path(checkpoint) if checkpoint is not None else Path(filename)
    if ckpt.is_dir():
        ckpt = ckpt / filename
    if not ckpt.exists():
        raise RuntimeError(f"mask generator {backend}: checkpoint {ckpt} not found: {how}")
    model = mod.sam_model_registry[key](checkpoint=str(ckpt)).to(device).eval()
    return SamAutomatic(mod.SamAutomaticMaskGenerator(model), f"{backend} ({ckpt.name})")
