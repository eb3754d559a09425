"""Build a scene from posed RGB-D frames: split, initialise, optimise, evaluate, write.

Held-out views: with ``heldout_every = k`` the frames k-1, 2k-1, ... (every k-th, counting
from 1) are never trained on; when a set has fewer than k frames the last one is held out.
A one-frame set cannot hold anything out, so it is refused unless ``heldout_every = 0``
(train on everything, no evaluation).

Evaluation renders each held-out frame at the *training* resolution (area-downscaled to
``train_max_width``) and reports the mean of the per-view PSNR over all pixels (peak 1.0)
and the median absolute depth error over all pixels with valid sensor depth, pooled over
the held-out views (a pixel the scene leaves empty counts with rendered depth 0).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robot_io.files import check_out_folder, read_json_file, replace_folder
from robot_io.frame import Frame
from robot_io.progress import ProgressFn, no_progress
from splat.config import SplatConfig
from splat.init import initialise
from splat.metrics import depth_abs_errors, psnr
from splat.optimise import OptimiseResult, optimise, prepare_view, render_view
from splat.ply import MAX_JSON_BYTES, SCENE_FILES, scene_files
from splat.scene import GaussianScene

REPORT_NAME = "report.json"
BUILD_FORMAT = "graspsplats-build"  # the tag in a build folder's .graspsplats marker
BUILD_FILES = SCENE_FILES | {REPORT_NAME}


def split_heldout(n: int, every: int) -> tuple[list[int], list[int]]:
    """(train, held-out) frame indices for ``n`` frames; see the module docstring."""
    if n == 0:
        raise ValueError("build: the data set has no frames")
    if every == 0:
        return list(range(n)), []
    if n == 1:
        raise ValueError(
            "build: the data set has 1 frame, so no view can be held out for evaluation; "
            "record more frames, or pass --heldout-every 0 to train on it without evaluation"
        )
    held = [i for i in range(n) if i % every == every - 1] or [n - 1]
    return [i for i in range(n) if i not in set(held)], held


def check_device(device: str) -> torch.device:
    """``torch.device(device)``, or ValueError when it is not usable here."""
    try:
        dev = torch.device(device)
    except RuntimeError as e:
        raise ValueError(f"build: unknown device {device!r}; use 'cpu' or 'cuda'") from e
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(
            f"build: device {device!r} requested but CUDA is not available "
            f"(torch {torch.__version__}); use --device cpu"
        )
    if dev.type not in ("cpu", "cuda"):
        raise ValueError(f"build: device {device!r} is not supported; use 'cpu' or 'cuda'")
    return dev


@torch.no_grad()
def evaluate(
    scene: GaussianScene,
    frames: Sequence[Frame],
    indices: Sequence[int],
    config: SplatConfig,
) -> dict[str, Any]:
    """Held-out quality of ``scene`` on ``frames[indices]`` (see the module docstring)."""
    psnrs, errors = [], []
    backend = None
    for i in indices:
        view = prepare_view(frames[i], config.train_max_width, scene.device)
        out = render_view(scene.params(), view, config)
        backend = getattr(out, "backend", backend)
        psnrs.append(psnr(out.rgb, view.rgb))
        errors.append(depth_abs_errors(out.depth, view.depth).cpu())
    err = torch.cat(errors) if errors else torch.zeros(0)
    return {
        "views": len(indices),
        "psnr": float(np.mean(psnrs)) if psnrs else None,
        "depth_median_abs_m": float(err.median()) if len(err) else None,
        "psnr_per_view": [round(p, 3) for p in psnrs],
        "backend": backend,
    }


@dataclass
class BuildResult:
    scene: GaussianScene
    report: dict[str, Any]
    optimisation: OptimiseResult


def build_scene(
    frames: Sequence[Frame],
    config: SplatConfig = SplatConfig(),
    *,
    device: str = "cpu",
    seed: int = 0,
    progress: ProgressFn = no_progress,
    features: Any = None,
    feature_config: Any = None,
    feature_cache: Any = None,
    on_scene: Callable[[GaussianScene], None] | None = None,
) -> BuildResult:
    """Initialise and optimise a scene on the training frames, evaluate the held-out ones.

    ``features`` (a :class:`splat.features.FeatureSource`, or None) adds the distillation
    loss of ``feature_config`` (:class:`splat.features.FeatureConfig`), with reference maps
    from ``feature_cache`` (:class:`splat.features.FeatureCache`; memory only if None).
    ``on_scene`` is called with the scene right after initialisation, so that a view can
    show it while it is optimised (from the ``progress`` callback, on this thread).
    Frames with simulator labels also give every Gaussian a ground-truth label
    (``scene.metadata["gt_labels"]``). Nothing is written; see :func:`write_build`.
    ``report`` has the keys of ``report.json``.
    """
    dev = check_device(device)
    t_start = time.perf_counter()
    train, held = split_heldout(len(frames), config.heldout_every)
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    scene = initialise([frames[i] for i in train], config, seed=seed, progress=progress).to(dev)
    t_init = time.perf_counter() - t0
    if on_scene is not None:
        on_scene(scene)
    feature_loss, t_feat, feat_report = None, 0.0, None
    if features is not None:
        from splat.features import FeatureConfig, features_metadata
        from splat.features.distill import prepare_distillation

        fcfg = feature_config or FeatureConfig()
        distill = prepare_distillation(
            scene,
            frames,
            train,
            features,
            fcfg,
            cache=feature_cache,
            seed=seed,
            progress=progress,
        )
        feature_loss, t_feat = distill.loss, distill.seconds
        feat_report = {
            **features_metadata(features),
            "config": asdict(fcfg),
            "cache_hits": distill.cache_hits,
            "cache_misses": distill.cache_misses,
        }
    result = optimise(
        scene,
        frames,
        config,
        train_indices=train,
        progress=progress,
        seed=seed,
        feature_loss=feature_loss,
    )
    t_lift, lift_report = 0.0, None
    if feature_loss is not None and fcfg.lift:
        t_lift, lift_report = _lift(scene, frames, train, distill.references, fcfg, progress)
    t1 = time.perf_counter()
    quality = evaluate(scene, frames, held, config)
    t_eval = time.perf_counter() - t1
    backend = quality.pop("backend") or _resolve_backend(config.backend, dev)
    report = {
        "gaussians": len(scene),
        "iterations": result.iterations,
        "device": str(dev),
        "backend": backend,
        "seconds": {
            "init": round(t_init, 3),
            "features": round(t_feat, 3),
            "optimise": round(result.seconds, 3),
            "lift": round(t_lift, 3),
            "evaluate": round(t_eval, 3),
            "total": round(time.perf_counter() - t_start, 3),
        },
        "heldout": quality,
        "frames": {"train": len(train), "heldout": held},
        "train_size": list(_train_size(frames[train[0]], config)),
        "final_loss": result.losses[-1] if result.losses else None,
        "config": asdict(config),
        "seed": seed,
    }
    scene.metadata["build"] = {k: report[k] for k in ("iterations", "device", "backend", "seed")}
    if feat_report is not None:
        feat_report["lift"] = lift_report
    report["features"] = feat_report
    if feat_report is not None:
        scene.metadata["features"] = {k: v for k, v in feat_report.items() if "cache" not in k}
    if any(f.labels is not None for f in frames):
        from splat.ground_truth import label_gaussians
        from splat.scene_objects import truth_objects

        gt = label_gaussians(scene.means, [frames[i] for i in train])
        scene.metadata["gt_labels"] = gt.to_metadata()
        scene.objects = truth_objects(gt.object_names, gt.object_ids, scene.means)
    return BuildResult(scene=scene, report=report, optimisation=result)


def _lift(scene, frames, train, references, fcfg, progress) -> tuple[float, dict[str, Any]]:
    """Lift the training views' references onto the Gaussians and fit their latents
    (:mod:`splat.features.lift`); returns (seconds, report)."""
    from splat.features.distill import decoder_kwargs
    from splat.features.lift import fit_decoder, fit_latents, lift_to_gaussians

    t0 = time.perf_counter()
    lifted = lift_to_gaussians(
        scene.means,
        [frames[i] for i in train],
        [references[i] for i in train],
        tolerance_m=fcfg.lift_tolerance_m,
    )
    scene.latents, fit = fit_latents(
        scene.latents,
        scene.decoder,
        lifted,
        lambda_part=fcfg.lambda_part,
        steps=fcfg.lift_steps,
        lr=fcfg.lift_lr,
        progress=progress,
    )
    report: dict[str, Any] = {"gaussians_fitted": fit.gaussians_fitted, **_losses(fit)}
    if fcfg.lift_decoder_steps > 0:
        scene.latents, decoder, dfit = fit_decoder(
            scene.latents,
            scene.decoder,
            lifted,
            lambda_part=fcfg.lambda_part,
            steps=fcfg.lift_decoder_steps,
            batch=fcfg.lift_decoder_batch,
            lr=fcfg.lift_lr,
            decoder_lr=fcfg.lift_decoder_lr,
            progress=progress,
        )
        scene.set_decoder(decoder, **decoder_kwargs(decoder))
        report["decoder"] = {**_losses(dfit), "seconds": round(dfit.seconds, 3)}
    seconds = time.perf_counter() - t0
    report["seconds"] = round(seconds, 3)
    return seconds, report


def _losses(fit: Any) -> dict[str, float | None]:
    """A fit report's losses, JSON-safe."""
    return {"loss_before": _finite(fit.loss_before), "loss_after": _finite(fit.loss_after)}


def _train_size(frame: Frame, config: SplatConfig) -> tuple[int, int]:
    from splat.optimise import train_size

    return train_size(frame.width, frame.height, config.train_max_width)


def _resolve_backend(backend: str, device: torch.device) -> str:
    from splat.raster import choose_backend

    return choose_backend(backend, device)


def check_build_out(out_dir: str | os.PathLike[str]) -> Path:
    """``out_dir`` as a Path, or ValueError when :func:`write_build` could not write it: it
    is a file or under one, its parent is not writable, or it is a non-empty folder that is
    not a build this program wrote (a ``.graspsplats`` marker of a build, build files only).
    Call it before the work, so that a bad ``--out`` fails fast."""
    out = Path(out_dir)
    check_out_folder(out, BUILD_FORMAT, BUILD_FILES, f"build: --out {out}")
    return out


def write_build(out_dir: str | os.PathLike[str], scene: GaussianScene, report: dict) -> Path:
    """Write the scene, ``report.json`` and the build marker as the folder ``out_dir``, by a
    whole-folder swap (:func:`robot_io.files.replace_folder`): an earlier build there is replaced,
    anything else is refused (:func:`check_build_out`) and left untouched."""
    out = check_build_out(out_dir)
    text = json.dumps(report, indent=2, default=float) + "\n"
    files = {**scene_files(scene), REPORT_NAME: text.encode()}
    replace_folder(out, BUILD_FORMAT, BUILD_FILES, files, f"build: --out {out}")
    return out


def read_build_report(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """The checked ``report.json`` of a build folder: FileNotFoundError when it is absent,
    ValueError naming the file when it is not a JSON object (at most ``MAX_JSON_BYTES``) or a
    field the product reads has the wrong type (``dataset`` a string, ``bench_key``,
    ``heldout`` objects)."""
    path = Path(folder) / REPORT_NAME
    report = read_json_file(path, MAX_JSON_BYTES)
    for key, kind in (("dataset", str), ("bench_key", dict), ("heldout", dict)):
        if key in report and not isinstance(report[key], kind):
            raise ValueError(
                f"{path}: {key} must be a {'string' if kind is str else 'JSON object'}, got "
                f"{type(report[key]).__name__} {report[key]!r:.80}"
            )
    return report


def _finite(x: float) -> float | None:
    return round(x, 5) if np.isfinite(x) else None
