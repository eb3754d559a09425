"""The decoders a scene file may name: the project's own classes, by name, never a path.

``scene.json`` says ``{"class": "feature_decoder", "kwargs": {...}}``; :func:`check_decoder_config`
refuses any other class, and any argument that is not one of the class's, of its exact type
and in range, naming the file and the field. Nothing named in a file is imported: the
registry's entries name their module here, in code. The weights are read with
``torch.load(weights_only=True)`` (:func:`build_decoder`).
"""

from __future__ import annotations

import importlib
import io
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from robot_io.files import json_kind as _kind
from robot_io.files import read_bounded

DECODER_NAME = "decoder.pt"
MAX_DECODER_BYTES = 2**30  # a decoder is a few MB; larger files are refused unread


@dataclass(frozen=True)
class DecoderArg:
    """One constructor argument of a known decoder: its type and, for ints, its range."""

    kind: type
    required: bool = True
    lo: int = 1
    hi: int = 4096  # dims above this would be a >100 MB decoder: not one this project makes


@dataclass(frozen=True)
class DecoderSpec:
    """A decoder class of this project, by module and name (imported only when used)."""

    name: str  # what scene.json says
    module: str
    qualname: str
    args: Mapping[str, DecoderArg]

    def cls(self) -> type[torch.nn.Module]:
        return getattr(importlib.import_module(self.module), self.qualname)


_FEATURE_DECODER = DecoderSpec(
    "feature_decoder",
    "splat.features.distill",
    "FeatureDecoder",
    {
        "latent_dim": DecoderArg(int),
        "out_dim": DecoderArg(int),
        "hidden": DecoderArg(int, required=False),
        "part": DecoderArg(bool, required=False),
    },
)


DECODERS: dict[str, DecoderSpec] = {
    "feature_decoder": _FEATURE_DECODER,
    "splat.features.distill:FeatureDecoder": _FEATURE_DECODER,
}


def decoder_name(cls: type) -> str:
    """The name a scene file gives decoder class ``cls``: its short name when it is one of
    :data:`DECODERS`, else ``module:Qualname`` (which save_scene refuses)."""
    for spec in DECODERS.values():
        if (cls.__module__, cls.__qualname__) == (spec.module, spec.qualname):
            return spec.name
    return f"{cls.__module__}:{cls.__qualname__}"


def check_decoder_config(cfg: Any, where: str) -> tuple[DecoderSpec, dict[str, Any]]:
    """(spec, kwargs) of a decoder config ``{"class", "kwargs"[, "file"]}``, or ValueError
    naming ``where`` and the field: unknown class, unexpected or missing argument, wrong
    type or out of range."""
    if not isinstance(cfg, dict):
        raise ValueError(f"{where}: decoder must be an object or null, got {_kind(cfg)}")
    extra = sorted(set(cfg) - {"class", "kwargs", "file"})
    if extra:
        raise ValueError(f"{where}: decoder has unexpected field(s) {extra}")
    name = cfg.get("class")
    if not isinstance(name, str) or name not in DECODERS:
        raise ValueError(
            f"{where}: decoder.class {name!r} is not a known decoder (known: {sorted(DECODERS)})"
        )
    if cfg.get("file", DECODER_NAME) != DECODER_NAME:
        raise ValueError(f"{where}: decoder.file {cfg['file']!r} must be {DECODER_NAME!r}")
    spec, kwargs = DECODERS[name], cfg.get("kwargs", {})
    if not isinstance(kwargs, dict):
        raise ValueError(f"{where}: decoder.kwargs must be an object, got {_kind(kwargs)}")
    unknown = sorted(set(kwargs) - set(spec.args))
    if unknown:
        raise ValueError(
            f"{where}: decoder.kwargs {unknown} not accepted by {name} (accepted: "
            f"{sorted(spec.args)})"
        )
    for key, arg in spec.args.items():
        field = f"{where}: decoder.kwargs.{key}"
        if key not in kwargs:
            if arg.required:
                raise ValueError(f"{field} is missing")
            continue
        v = kwargs[key]
        if type(v) is not arg.kind:  # exact: a bool is not an int, a float is not an int
            raise ValueError(f"{field} must be {arg.kind.__name__}, got {_kind(v)}")
        if arg.kind is int and not arg.lo <= v <= arg.hi:
            raise ValueError(f"{field} = {v} is out of range [{arg.lo}, {arg.hi}]")
    return spec, dict(kwargs)


def build_decoder(
    sidecar: Path, cfg: dict[str, Any], latent_dim: int, weights: Path
) -> torch.nn.Module:
    """The decoder that ``cfg`` (from ``sidecar``) names, for a scene of ``latent_dim``
    latents, with the weights in ``weights``; ValueError naming the file otherwise."""
    spec, kwargs = check_decoder_config(cfg, str(sidecar))
    if "latent_dim" in kwargs and kwargs["latent_dim"] != latent_dim:
        raise ValueError(
            f"{sidecar}: decoder.kwargs.latent_dim = {kwargs['latent_dim']} but the scene has "
            f"{latent_dim} latents"
        )
    try:
        decoder = spec.cls()(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{sidecar}: cannot build decoder {cfg['class']}: {e}") from e
    raw = read_bounded(weights, MAX_DECODER_BYTES)
    try:
        state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except Exception as e:  # any unpickling failure means a bad file
        raise ValueError(f"{weights}: not a torch weights file: {e}") from e
    if not isinstance(state, dict) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()
    ):
        raise ValueError(f"{weights}: not a state_dict (name -> tensor)")
    bad = [k for k, v in state.items() if v.is_floating_point() and not bool(v.isfinite().all())]
    if bad:
        raise ValueError(f"{weights}: non-finite values (NaN/inf) in {bad}")
    try:
        decoder.load_state_dict(state)
    except RuntimeError as e:
        raise ValueError(f"{weights}: decoder weights do not fit {cfg['class']}: {e}") from e
    return decoder
