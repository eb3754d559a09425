"""Depth-supervised optimisation of a :class:`GaussianScene` against posed RGB-D frames.

Adam with 3DGS's per-parameter learning rates (position decays exponentially with the
scene extent), loss ``λ_rgb·L1(rgb) + λ_depth·L1(depth)`` on training images downscaled to
``config.train_max_width``, one (or ``batch_views``) random training view per step, and a
hook for the feature loss of the features stage. A per-Gaussian mask freezes everything
outside it (partial re-optimisation after an object moved); per-pixel masks restrict the
loss. Runs are deterministic on CPU for a given seed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Frame
from robot_io.progress import ProgressFn, no_progress
from splat.config import SplatConfig
from splat.losses import rgb_depth_loss
from splat.scene import PARAM_NAMES, GaussianScene, sh_dc_to_rgb

# feature_loss(render, frame_index) -> scalar loss tensor; ``render.features`` holds the
# rendered latents [h,w,D] at the training resolution.
FeatureLossFn = Callable[[Any, int], torch.Tensor]
Rasterizer = Callable[..., Any]


@dataclass(frozen=True)
class TrainView:
    """A frame at training resolution, as tensors on the training device."""

    rgb: torch.Tensor  # [h,w,3] float32 in [0,1]
    depth: torch.Tensor  # [h,w] float32 [m], 0 = invalid
    K: torch.Tensor  # [3,3] float32, for the downscaled image
    T_cam_world: torch.Tensor  # [4,4] float32 (world -> camera)
    width: int
    height: int
    pixel_mask: torch.Tensor | None = None  # [h,w] bool


@dataclass
class OptimiseResult:
    """What an optimisation run did (the scene itself is updated in place)."""

    iterations: int
    seconds: float
    gaussians: int
    losses: list[float] = field(default_factory=list)  # total loss per iteration
    parts: dict[str, float] = field(default_factory=dict)  # last iteration's loss parts


def train_size(width: int, height: int, max_width: int) -> tuple[int, int]:
    """(w, h) of an image downscaled (never upscaled) to at most ``max_width`` wide."""
    if width <= max_width:
        return width, height
    s = max_width / width
    return max_width, max(1, round(height * s))


def prepare_view(
    frame: Frame,
    max_width: int,
    device: str | torch.device = "cpu",
    pixel_mask: np.ndarray | torch.Tensor | None = None,  # [H,W] bool at frame resolution
) -> TrainView:
    """``frame`` area-downscaled to at most ``max_width`` pixels wide.

    Depth is averaged over valid sensor pixels only and kept where at least half of the
    block was valid, so holes do not drag the average towards zero.
    """
    H, W = frame.height, frame.width
    w, h = train_size(W, H, max_width)
    rgb = torch.from_numpy(np.ascontiguousarray(frame.rgb)).float().div(255.0)
    depth = torch.from_numpy(np.nan_to_num(frame.depth.astype(np.float32), nan=0.0))
    depth = depth.clamp(min=0.0)
    valid = (depth > 0).float()
    mask_t = None if pixel_mask is None else torch.as_tensor(pixel_mask).float()
    K = torch.as_tensor(frame.K, dtype=torch.float64).clone()
    if (w, h) != (W, H):

        def area(x: torch.Tensor) -> torch.Tensor:  # [H,W,C] -> [h,w,C]
            return F.interpolate(x.permute(2, 0, 1)[None], size=(h, w), mode="area")[0].permute(
                1, 2, 0
            )

        rgb = area(rgb)
        frac = area(valid[..., None])[..., 0]
        dsum = area((depth * valid)[..., None])[..., 0]
        depth = torch.where(frac >= 0.5, dsum / frac.clamp(min=1e-6), torch.zeros_like(dsum))
        if mask_t is not None:
            mask_t = area(mask_t[..., None])[..., 0]
        # Pixel centres: u' + 0.5 = (u + 0.5) * s.
        sx, sy = w / W, h / H
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    T_world_cam = torch.as_tensor(frame.T_world_cam, dtype=torch.float64)
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    T_cam_world = torch.eye(4, dtype=torch.float64)
    T_cam_world[:3, :3] = R.T
    T_cam_world[:3, 3] = -R.T @ t
    return TrainView(
        rgb=rgb.contiguous().to(device),
        depth=depth.contiguous().to(device),
        K=K.float().to(device),
        T_cam_world=T_cam_world.float().to(device),
        width=w,
        height=h,
        pixel_mask=None if mask_t is None else (mask_t >= 0.5).to(device),
    )


def default_rasterizer() -> Rasterizer:
    from splat.raster import rasterize  # lazy: keeps `import splat` light

    return rasterize


def render_view(
    params: dict[str, torch.Tensor],  # PARAM_NAMES -> tensors (may require grad)
    view: TrainView,
    config: SplatConfig,
    *,
    with_features: bool = False,
    rasterizer: Rasterizer | None = None,
) -> Any:
    """Render colour, expected depth (and latents) of ``params`` into ``view``."""
    rasterize = rasterizer or default_rasterizer()
    return rasterize(
        params["means"],
        params["quats"],
        params["log_scales"],
        torch.sigmoid(params["opacity_logits"]),
        sh_dc_to_rgb(params["sh_dc"]),
        view.K,
        view.T_cam_world,
        view.width,
        view.height,
        features=params["latents"] if with_features else None,
        backend=config.backend,
        near=config.near_m,
        far=config.far_m,
        background=torch.tensor(config.background, device=view.rgb.device),
    )


def scene_extent(frames: Sequence[Frame], means: torch.Tensor) -> float:
    """3DGS's "spatial_lr_scale": 1.1 x the largest camera distance from their centroid;
    the cloud's half-diagonal when the cameras barely move (a single or static view)."""
    c = np.stack([f.T_world_cam[:3, 3] for f in frames])
    r = float(np.linalg.norm(c - c.mean(0), axis=1).max()) * 1.1
    if r < 1e-2 and len(means):
        m = means.detach().cpu()
        r = float((m.max(0).values - m.min(0).values).norm()) / 2
    return max(r, 1e-3)


def _exp_decay(lr0: float, lr1: float, t: float) -> float:
    return math.exp(math.log(lr0) * (1 - t) + math.log(lr1) * t)


def _learning_rates(config: SplatConfig, extent: float) -> dict[str, float]:
    return {
        "means": config.lr_means * extent,
        "quats": config.lr_quats,
        "log_scales": config.lr_scales,
        "opacity_logits": config.lr_opacity,
        "sh_dc": config.lr_colors,
        "latents": config.lr_latents,
    }


def _reindex(
    opt: torch.optim.Adam, params: dict[str, torch.Tensor], idx: torch.Tensor, fresh: torch.Tensor
) -> dict[str, torch.Tensor]:
    """New leaf parameters ``old[idx]`` with their Adam moments carried over (zeroed for
    rows where ``fresh``); swaps them into ``opt`` in place."""
    out = {}
    for group in opt.param_groups:
        name = group.get("name")
        if name not in params:
            continue
        old = group["params"][0]
        new = old.detach()[idx].clone().requires_grad_(True)
        state = opt.state.pop(old, None)
        if state:
            for key in ("exp_avg", "exp_avg_sq"):
                s = state[key][idx].clone()
                s[fresh] = 0
                state[key] = s
            opt.state[new] = state
        group["params"][0] = new
        out[name] = new
    return out


def optimise(
    scene: GaussianScene,
    frames: Sequence[Frame],
    config: SplatConfig = SplatConfig(),
    *,
    train_indices: Sequence[int] | None = None,
    progress: ProgressFn = no_progress,
    mask: torch.Tensor | None = None,  # [N] bool: only these Gaussians change
    pixel_masks: Sequence[np.ndarray | torch.Tensor | None] | None = None,  # per frame [H,W]
    feature_loss: FeatureLossFn | None = None,
    seed: int = 0,
    rasterizer: Rasterizer | None = None,
) -> OptimiseResult:
    """Fit ``scene`` (in place) to ``frames[train_indices]`` for ``config.iterations`` steps.

    ``mask`` freezes every Gaussian outside it bit-exactly (and disables densification);
    ``pixel_masks[i]`` (frame resolution, bool) restricts frame i's loss to its pixels.
    ``feature_loss(render, frame_index)`` is added to the loss, with the latents rendered
    into ``render.features``; the scene's decoder, if any, is then trained as well.
    ``rasterizer`` defaults to :func:`splat.raster.rasterize`.
    """
    t0 = time.perf_counter()
    device = scene.device
    indices = list(range(len(frames))) if train_indices is None else list(train_indices)
    if not indices:
        raise ValueError("optimise: no training frames")
    if any(not 0 <= i < len(frames) for i in indices):
        raise ValueError(f"optimise: train_indices out of range for {len(frames)} frames")
    if pixel_masks is not None and len(pixel_masks) != len(frames):
        raise ValueError(
            f"optimise: pixel_masks has {len(pixel_masks)} entries for {len(frames)} frames"
        )
    n0 = len(scene)
    if mask is not None:
        mask = torch.as_tensor(mask, device=device)
        if mask.dtype != torch.bool or mask.shape != (n0,):
            raise ValueError(
                f"optimise: mask must be bool [{n0}], got {mask.dtype} {tuple(mask.shape)}"
            )
    views = {
        i: prepare_view(
            frames[i],
            config.train_max_width,
            device,
            None if pixel_masks is None else pixel_masks[i],
        )
        for i in indices
    }
    extent = scene_extent([frames[i] for i in indices], scene.means)
    lrs = _learning_rates(config, extent)
    params = {k: v.detach().clone().requires_grad_(True) for k, v in scene.params().items()}
    if params["latents"].shape[1] == 0 or feature_loss is None:
        params["latents"].requires_grad_(False)  # nothing supervises the latents
    groups = [
        {"params": [params[k]], "lr": lrs[k], "name": k}
        for k in PARAM_NAMES
        if params[k].requires_grad
    ]
    if feature_loss is not None and scene.decoder is not None:
        groups.append(
            {"params": list(scene.decoder.parameters()), "lr": config.lr_decoder, "name": "decoder"}
        )
    opt = torch.optim.Adam(groups, eps=1e-15)
    frozen = None
    if mask is not None:
        frozen = {k: v.detach()[~mask].clone() for k, v in params.items()}
    densify = config.densify and mask is None
    grad_accum = torch.zeros(n0, device=device)
    grad_count = torch.zeros(n0, device=device)
    gen = torch.Generator().manual_seed(seed)
    result = OptimiseResult(iterations=config.iterations, seconds=0.0, gaussians=n0)
    total = config.iterations
    for it in range(total):
        t = it / max(total - 1, 1)
        for g in opt.param_groups:
            if g["name"] == "means":
                g["lr"] = extent * _exp_decay(config.lr_means, config.lr_means_final, t)
        pick = torch.randperm(len(indices), generator=gen)[: config.batch_views].tolist()
        opt.zero_grad(set_to_none=True)
        loss_sum = 0.0
        for j in pick:
            fi = indices[j]
            view = views[fi]
            out = render_view(
                params, view, config, with_features=feature_loss is not None, rasterizer=rasterizer
            )
            loss, parts = rgb_depth_loss(
                out.rgb,
                out.depth,
                view.rgb,
                view.depth,
                lambda_rgb=config.lambda_rgb,
                lambda_depth=config.lambda_depth,
                pixel_mask=view.pixel_mask,
            )
            if feature_loss is not None:
                lf = feature_loss(out, fi)
                parts["feature"] = float(lf.detach())
                loss = loss + lf
            loss = loss / len(pick)
            loss.backward()
            loss_sum += float(loss.detach())
        if frozen is not None:
            for p in params.values():
                if p.grad is not None:
                    p.grad[~mask] = 0
        if densify and params["means"].grad is not None:
            gn = params["means"].grad.detach().norm(dim=-1)
            grad_accum += gn
            grad_count += (gn > 0).float()
        opt.step()
        with torch.no_grad():
            if frozen is not None:
                # Adam with all-zero gradients leaves rows unchanged; restoring them makes
                # the guarantee independent of optimiser details.
                for k, p in params.items():
                    p[~mask] = frozen[k]
        if (
            densify
            and config.densify_from <= it + 1 <= config.densify_until
            and (it + 1) % config.densify_every == 0
        ):
            params, grad_accum, grad_count = _densify_and_prune(
                opt, params, grad_accum, grad_count, config, extent
            )
        result.losses.append(loss_sum)
        result.parts = parts
        if (it + 1) % 10 == 0 or it + 1 == total:
            progress("optimise", it + 1, total)
    scene.set_params({k: v.detach().requires_grad_(False) for k, v in params.items()})
    result.gaussians = len(scene)
    result.seconds = time.perf_counter() - t0
    return result


def _densify_and_prune(
    opt: torch.optim.Adam,
    params: dict[str, torch.Tensor],
    grad_accum: torch.Tensor,  # [N]
    grad_count: torch.Tensor,  # [N]
    config: SplatConfig,
    extent: float,
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    """Clone small Gaussians whose mean position gradient is large (under-reconstructed
    regions), drop nearly transparent or huge ones; resets the gradient statistics."""
    with torch.no_grad():
        n = params["means"].shape[0]
        avg = grad_accum / grad_count.clamp(min=1)
        max_scale = params["log_scales"].exp().max(-1).values
        opacity = torch.sigmoid(params["opacity_logits"])
        keep = (opacity >= config.prune_opacity) & (
            max_scale <= config.prune_scale_fraction * extent
        )
        clone = keep & (avg > config.densify_grad_threshold) & (max_scale <= 0.01 * extent)
        kept = torch.nonzero(keep).squeeze(1)
        cloned = torch.nonzero(clone).squeeze(1)
        idx = torch.cat([kept, cloned])
        fresh = torch.zeros(len(idx), dtype=torch.bool, device=idx.device)
        fresh[len(kept) :] = True
    if len(idx) == n and not fresh.any():
        return params, torch.zeros_like(grad_accum), torch.zeros_like(grad_count)
    new = _reindex(opt, params, idx, fresh)
    for k, v in params.items():
        if k not in new:  # not optimised (e.g. unsupervised latents): just reindex
            new[k] = v.detach()[idx].clone()
    m = len(idx)
    zeros = torch.zeros(m, device=grad_accum.device)
    return new, zeros, zeros.clone()
