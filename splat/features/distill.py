"""Feature distillation: rendered latents -> two-head MLP -> cosine loss to the references.

Each Gaussian carries a low-dimensional latent; the rasteriser composites latents like
colours; a shallow MLP (paper: 1x1 convolutions, i.e. per pixel) decodes the rendered latent
into an object-level and a part-level feature in the reference space. The loss on each view
is ``λ_feature · (L_obj + λ_part · L_part)`` with ``L = mean(1 - cos)`` over the reference's
valid cells.

Where the loss is taken (``FeatureConfig.loss_grid``): ``"reference"`` (default) area-pools
the rendered, decoded features down to the coarse reference grid and compares cell with
cell. That is the forward model of a patch feature (a cell is the average of what lies
inside it), so a sharp 3-D feature field is the optimum and several views with shifted
cell boundaries can resolve detail finer than one cell. (The pooling is done on the
decoder's hidden layer: the heads are affine, so it equals pooling the decoded pixels, and
the heads then run on the cells only.) ``"render"`` bilinearly upsamples
the references to the training resolution instead (a zeroed invalid cell only shortens the
blended vector, which a cosine ignores); there, the blur of the cells is itself the target.
Measured in ``graspsplats bench query``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F  # noqa: N812
from torch import nn

from robot_io.frame import Frame
from robot_io.progress import ProgressFn, no_progress
from splat.features.cache import FeatureCache
from splat.features.protocols import FeatureSource, ReferenceFeatures
from splat.scene import GaussianScene

HEADS = ("object", "part")


class FeatureDecoder(nn.Module):
    """latent [...,D] -> (object [...,C], part [...,C] or None): Linear-ReLU-Linear per head
    (the released code's 1x1 conv 32->256, ReLU, two 768-d heads; smaller here for CPU)."""

    def __init__(self, latent_dim: int, out_dim: int, hidden: int = 64, part: bool = True):
        super().__init__()
        if latent_dim < 1 or out_dim < 1 or hidden < 1:
            raise ValueError(
                f"FeatureDecoder: dims must be >= 1 (latent {latent_dim}, out {out_dim}, "
                f"hidden {hidden})"
            )
        self.latent_dim, self.out_dim, self.hidden_dim = latent_dim, out_dim, hidden
        self.trunk = nn.Linear(latent_dim, hidden)
        self.object_head = nn.Linear(hidden, out_dim)
        self.part_head = nn.Linear(hidden, out_dim) if part else None

    @property
    def has_part(self) -> bool:
        return self.part_head is not None

    def hidden(self, z: torch.Tensor) -> torch.Tensor:  # [...,D] -> [...,H]
        return F.relu(self.trunk(z))

    def head(self, name: str) -> nn.Linear:
        if name not in HEADS:
            raise ValueError(f"FeatureDecoder: unknown head {name!r}; use one of {HEADS}")
        h = self.object_head if name == "object" else self.part_head
        if h is None:
            raise ValueError("FeatureDecoder: this scene was distilled without the part branch")
        return h

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        h = self.hidden(z)
        part = self.part_head(h) if self.part_head is not None else None
        return self.object_head(h), part


def decoder_kwargs(decoder: FeatureDecoder) -> dict[str, Any]:
    """Constructor kwargs that rebuild ``decoder`` (for ``GaussianScene.set_decoder``)."""
    return {
        "latent_dim": decoder.latent_dim,
        "out_dim": decoder.out_dim,
        "hidden": decoder.hidden_dim,
        "part": decoder.has_part,
    }


def head_gram(head: nn.Linear) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``WᵀW`` [H,H], ``Wᵀb`` [H] and ``b·b`` [] of an affine head (weights detached):
    with them, ``|W h + b|`` needs no decoding into the output space (:func:`head_norm_sq`)."""
    W, b = head.weight.detach(), head.bias.detach()
    return W.T @ W, W.T @ b, b @ b


def head_norm_sq(
    hidden: torch.Tensor,  # [M,H]
    gram: tuple[torch.Tensor, torch.Tensor, torch.Tensor],  # head_gram(head)
) -> torch.Tensor:  # -> [M] |W h + b|²
    G, Wb, bb = gram
    return ((hidden @ G) * hidden).sum(-1) + 2 * (hidden @ Wb) + bb


def cosine_loss(
    pred: torch.Tensor,  # [h,w,C]
    target: torch.Tensor,  # [h,w,C] (any norm)
    valid: torch.Tensor,  # [h,w] bool
) -> torch.Tensor:
    """Mean ``1 - cos(pred, target)`` over valid pixels; 0 (still in the graph) if none."""
    if not bool(valid.any()):
        return pred.sum() * 0.0
    p, t = pred[valid], target[valid]
    return (1.0 - F.cosine_similarity(p, t, dim=-1, eps=1e-6)).mean()


def pool_to_grid(
    feat: torch.Tensor,  # [H,W,C]
    size: tuple[int, int],  # (h, w)
) -> torch.Tensor:  # -> [h,w,C]
    """Area average of a feature map over the cells of an ``h x w`` grid (cells may span a
    fractional number of pixels: adaptive average pooling)."""
    return F.adaptive_avg_pool2d(feat.permute(2, 0, 1)[None], size)[0].permute(1, 2, 0)


def resize_reference(
    feat: torch.Tensor,  # [h,w,C]
    valid: torch.Tensor,  # [h,w] bool
    size: tuple[int, int],  # (H, W)
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear resize of a coarse map and its mask to ``size``: ([H,W,C], [H,W] bool)."""
    f = F.interpolate(feat.permute(2, 0, 1)[None].float(), size=size, mode="bilinear",
                      align_corners=False)[0].permute(1, 2, 0)  # fmt: skip
    v = F.interpolate(valid[None, None].float(), size=size, mode="bilinear", align_corners=False)
    return f, v[0, 0] > 0.5


@dataclass(frozen=True)
class FeatureConfig:
    """Configuration of the feature branch of a build."""

    hidden: int = 64
    """Decoder hidden width (released code: 256; 64 keeps CPU decoding cheap)."""
    part_branch: bool = True
    """Distil the part-level features too (the ablation turns it off)."""
    lambda_feature: float = 0.1
    """Weight of the whole feature loss against colour/depth (released code: 0.1)."""
    lambda_part: float = 0.5
    """Weight λ of the part term in ``L_obj + λ·L_part`` (paper 2.0, released code 0.5)."""
    latent_init_std: float = 0.1
    """Latents start as N(0, std²) rather than zero so that Gaussians differ from step 1."""
    loss_grid: str = "reference"
    """Where the cosine loss is taken (module docstring): ``"reference"``, the rendered
    features area-pooled to the reference cells (when the render has at least as many
    pixels per side as the reference; else as ``"render"``), or ``"render"``, the
    references upsampled to the render (the first implementation)."""
    lift: bool = True
    """After the optimisation, fit each seen Gaussian's latent to its reference features
    lifted from the full-resolution training views (:mod:`splat.features.lift`); False keeps
    the distilled latents (the ablation)."""
    lift_tolerance_m: float = 0.01
    """A view sees a Gaussian when the sensor depth at its centre's pixel is within this of
    the centre's depth [m]."""
    lift_steps: int = 200
    """Adam steps of the latent fit (full batch). Lifting and fit together took 1.3-2.5 s in
    ``bench query`` and about 5.6 s in the static bench's builds (18.6k Gaussians)."""
    lift_lr: float = 0.01
    """Adam learning rate of the latent fit."""
    lift_decoder_steps: int = 300
    """Adam steps of the second stage of the fit, which trains the decoder with the latents
    on the lifted features (:func:`splat.features.lift.fit_decoder`); 0 keeps the decoder
    as distilled (the last sessions' builds). 4.2 s on 18.6k Gaussians run alone, about
    9 s inside the static bench's engine builds, where franky-sim's loop holds half a core."""
    lift_decoder_batch: int = 2048
    """Gaussians per step of that stage (a full batch decodes every Gaussian into the
    reference space each step: 22 s instead of 4 s, and no better on the bench scenes)."""
    lift_decoder_lr: float = 1e-3
    """Adam learning rate of the decoder's weights in that stage (the latents use lift_lr)."""

    def __post_init__(self) -> None:
        if self.hidden < 1 or self.lambda_feature < 0 or self.lambda_part < 0:
            raise ValueError(f"FeatureConfig: invalid values {self}")
        if self.lift_tolerance_m <= 0 or self.lift_steps < 0 or self.lift_lr <= 0:
            raise ValueError(
                f"FeatureConfig: lift_tolerance_m and lift_lr must be > 0 and lift_steps >= 0, "
                f"got {self.lift_tolerance_m}, {self.lift_lr}, {self.lift_steps}"
            )
        if self.lift_decoder_steps < 0 or self.lift_decoder_batch < 1 or self.lift_decoder_lr <= 0:
            raise ValueError(
                "FeatureConfig: lift_decoder_steps must be >= 0, lift_decoder_batch >= 1 and "
                f"lift_decoder_lr > 0, got {self.lift_decoder_steps}, "
                f"{self.lift_decoder_batch}, {self.lift_decoder_lr}"
            )
        if self.loss_grid not in ("reference", "render"):
            raise ValueError(
                f"FeatureConfig: loss_grid must be 'reference' or 'render', got {self.loss_grid!r}"
            )


@dataclass
class Distillation:
    """What :func:`prepare_distillation` set up: the loss hook and its bookkeeping."""

    loss: Callable[[Any, int], torch.Tensor]
    references: dict[int, ReferenceFeatures]
    source_name: str
    seconds: float
    cache_hits: int
    cache_misses: int


def make_feature_loss(
    decoder: FeatureDecoder,
    references: dict[int, ReferenceFeatures],
    config: FeatureConfig,
) -> Callable[[Any, int], torch.Tensor]:
    """``loss(render, frame_index)`` for :func:`splat.optimise.optimise`'s hook."""

    def loss(render: Any, frame_index: int) -> torch.Tensor:
        z = render.features  # [h,w,D]
        refs = references.get(frame_index)
        if z is None or refs is None:
            raise ValueError(
                f"feature loss: no rendered latents / references for frame {frame_index}"
            )
        size = (int(z.shape[0]), int(z.shape[1]))
        grid = refs.size
        dev = z.device
        if config.loss_grid == "reference" and size[0] >= grid[0] and size[1] >= grid[1]:
            # Pool the hidden layer, then decode the cells: the heads are affine, so this is
            # the cell average of the decoded pixels, at a fraction of the heads' cost.
            h = pool_to_grid(decoder.hidden(z), grid)
            obj = decoder.object_head(h)
            part = decoder.part_head(h) if decoder.part_head is not None else None
            total = cosine_loss(obj, refs.object_map.to(dev), refs.object_valid.to(dev))
            if part is not None and config.lambda_part > 0:
                lp = cosine_loss(part, refs.part_map.to(dev), refs.part_valid.to(dev))
                total = total + config.lambda_part * lp
            return config.lambda_feature * total
        obj, part = decoder(z)
        t, v = resize_reference(refs.object_map.to(dev), refs.object_valid.to(dev), size)
        total = cosine_loss(obj, t, v)
        if part is not None and config.lambda_part > 0:
            t, v = resize_reference(refs.part_map.to(dev), refs.part_valid.to(dev), size)
            total = total + config.lambda_part * cosine_loss(part, t, v)
        return config.lambda_feature * total

    return loss


def prepare_distillation(
    scene: GaussianScene,
    frames: Sequence[Frame],
    train_indices: Sequence[int],
    source: FeatureSource,
    config: FeatureConfig = FeatureConfig(),
    *,
    cache: FeatureCache | None = None,
    seed: int = 0,
    progress: ProgressFn = no_progress,
) -> Distillation:
    """Compute (or load) the training views' references, attach a fresh
    :class:`FeatureDecoder` to ``scene`` and randomise its latents; returns the loss hook."""
    if scene.latent_dim < 1:
        raise ValueError("features: the scene has latent_dim 0; build with latent_dim >= 1")
    t0 = time.perf_counter()
    cache = cache if cache is not None else FeatureCache(None)
    refs_list = cache.get(source, [frames[i] for i in train_indices], progress=progress)
    refs = dict(zip(train_indices, refs_list))
    dims = {r.dim for r in refs_list}
    if dims != {source.dim}:
        raise ValueError(
            f"features: {source.name} produced dims {sorted(dims)}, expected {source.dim}"
        )
    gen = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        decoder = FeatureDecoder(scene.latent_dim, source.dim, config.hidden, config.part_branch)
    decoder = decoder.to(scene.device)
    scene.set_decoder(decoder, **decoder_kwargs(decoder))
    noise = torch.randn(scene.latents.shape, generator=gen) * config.latent_init_std
    scene.latents = noise.to(scene.device)
    return Distillation(
        loss=make_feature_loss(decoder, refs, config),
        references=refs,
        source_name=source.name,
        seconds=time.perf_counter() - t0,
        cache_hits=cache.hits,
        cache_misses=cache.misses,
    )
