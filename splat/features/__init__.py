"""Reference features for distillation and their text encoders.

Backends (``--features``):

- ``sim``: :class:`~splat.features.sim_labels.SimLabelFeatures`, "sim-labels (ground-truth
  names embedded by all-MiniLM-L6-v2)", for simulated data sets that carry labels;
- ``maskclip``: :class:`~splat.features.maskclip.MaskCLIPFeatures`, dense CLIP features
  (MaskCLIP) pooled in SAM-family masks, for real data; needs local CLIP weights;
- ``none``: no features (the scene cannot be queried by text; geometric proposals work).

Heavy modules (transformers) are imported only when a backend is made.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from robot_io.frame import Frame
from splat.features.cache import FeatureCache, default_cache_dir
from splat.features.distill import FeatureConfig, FeatureDecoder, cosine_loss
from splat.features.protocols import FeatureSource, ReferenceFeatures, TextEncoder

BACKENDS = ("sim", "maskclip", "none")

__all__ = [
    "BACKENDS",
    "FeatureCache",
    "FeatureConfig",
    "FeatureDecoder",
    "FeatureSource",
    "ReferenceFeatures",
    "TextEncoder",
    "cosine_loss",
    "default_cache_dir",
    "features_metadata",
    "make_feature_source",
    "resolve_backend",
    "text_encoder_from_metadata",
]


def resolve_backend(backend: str, frames: Sequence[Frame]) -> str:
    """``backend`` with ``"auto"`` decided: ``"sim"`` when the frames carry simulator
    labels (a simulated scan), else ``"none"``; any other name is returned as it is."""
    if backend != "auto":
        return backend
    return "sim" if any(f.labels is not None for f in frames) else "none"


def make_feature_source(backend: str, **options: Any) -> FeatureSource | None:
    """The feature source named by ``--features`` (None for ``"none"``)."""
    if backend == "none":
        return None
    if backend == "sim":
        from splat.features.sim_labels import SimLabelFeatures

        return SimLabelFeatures(**options)
    if backend == "maskclip":
        from splat.features.maskclip import MaskCLIPFeatures

        return MaskCLIPFeatures.from_pretrained(**options)
    raise ValueError(f"unknown feature backend {backend!r}; use one of {', '.join(BACKENDS)}")


def features_metadata(source: FeatureSource) -> dict[str, Any]:
    """What a scene records about its features, enough to rebuild the text encoder."""
    meta: dict[str, Any] = {
        "name": source.name,
        "dim": source.dim,
        "cache_key": source.cache_key(),
        "text_encoder": source.text_encoder().name,
    }
    extra = getattr(source, "metadata", None)
    meta.update(extra() if callable(extra) else {"backend": "sim"})
    return meta


def text_encoder_from_metadata(meta: dict[str, Any]) -> TextEncoder:
    """The text encoder of a scene's features (``scene.metadata["features"]``)."""
    backend = meta.get("backend", "sim")
    if backend == "sim":
        from splat.features.text_minilm import MODEL_NAME, cached_minilm

        if meta.get("text_encoder", MODEL_NAME) != MODEL_NAME:
            raise ValueError(f"scene features use text encoder {meta['text_encoder']!r}, unknown")
        return cached_minilm()
    if backend == "maskclip":
        from splat.features.maskclip import CLIPTextEncoder

        return CLIPTextEncoder.from_pretrained(meta["weights"])
    raise ValueError(f"scene features come from an unknown backend {backend!r}")
