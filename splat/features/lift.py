"""Feature lifting: each Gaussian's reference features, averaged over the training views that
see its centre, and the latents fitted to them through the distilled decoder.

Why, after distillation: the distillation loss compares *rendered* features with the coarse
reference cells (about 1/14 of the image) at the training resolution (96 px wide by
default), so a Gaussian near an object's edge only has to make a cell's average right; many
Gaussians at the bottom of an object, where the cells blend it with the table, decode
closer to "table" than to the object (seen on the bench scenes: most Gaussians the object
query missed had "table" as their best object). Lifting looks at each Gaussian's own pixel
in every full-resolution view instead: where its centre projects, with the sensor depth
there within ``lift_tolerance_m`` of the centre's depth (visible, not occluded), it takes
the reference map's bilinear sample (the coarse map upsampled, as a point-based method
does) and averages the unit vectors over the views. Training-free lifting of 2-D features
onto Gaussians is published practice (e.g. LUDVIG, Marrie et al. 2024); the fit keeps the
scene's representation (low-dimensional latents + the shared decoder), so rendering and
querying are unchanged.

The fit has two stages. :func:`fit_latents` moves only the latents of the Gaussians that
some view saw, through the decoder as distilled. Its loss is :func:`lifted_loss`, which uses
that the heads are affine: ``cos(W h + b, t) = (h·Wᵀt + b·t) / sqrt(hᵀ WᵀW h + 2 h·Wᵀb +
b·b)``, so a step costs ``[N,H]x[H,H]`` instead of decoding ``N`` Gaussians into the
``C``-dimensional space; :func:`lifted_loss_reference` is its plain twin (decode, then
cosine), which the tests hold it against (values and gradients).

:func:`fit_decoder` then trains the decoder with the latents, on random batches of
Gaussians. Why: the distillation weighs a word by the pixels it covers, so the decoder of a
scene where a small object was seen in few views may not produce that word at all. In 5 of
24 bench arrangements the block's Gaussians could not be fitted above cosine 0.62 to
"block" (the query floor is 0.65), and in one the mug's stopped at 0.67; training the
decoder on the lifted features brings them to 0.96-0.99 IoU. The Gaussians no view saw are
held to what they decoded to before, so a changed decoder does not change them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Frame
from robot_io.progress import ProgressFn, no_progress
from splat.features.distill import cosine_loss, head_gram, head_norm_sq
from splat.features.protocols import ReferenceFeatures


def sample_map_bilinear(
    fmap: torch.Tensor,  # [h,w,C] coarse map covering the whole image
    valid: torch.Tensor,  # [h,w] bool
    uv: np.ndarray,  # [M,2] integer pixel coordinates (u = column, v = row)
    image_hw: tuple[int, int],  # (H, W) of the full image
) -> tuple[torch.Tensor, torch.Tensor]:  # -> features [M,C] (invalid cells ignored), weight [M]
    """Each pixel centre's bilinear sample of the valid cells of ``fmap``, and the share of
    its bilinear weight that fell on valid cells (features are renormalised by that share)."""
    H, W = image_hw
    m = len(uv)
    if m == 0:
        return torch.zeros(0, fmap.shape[-1]), torch.zeros(0)
    g = torch.empty(1, 1, m, 2)
    g[0, 0, :, 0] = torch.from_numpy((uv[:, 0] + 0.5) / W * 2 - 1)
    g[0, 0, :, 1] = torch.from_numpy((uv[:, 1] + 0.5) / H * 2 - 1)
    vf = valid.float()
    x = (fmap.float() * vf[..., None]).permute(2, 0, 1)[None]  # [1,C,h,w]
    s = F.grid_sample(x, g, mode="bilinear", padding_mode="border", align_corners=False)
    w = F.grid_sample(
        vf[None, None], g, mode="bilinear", padding_mode="border", align_corners=False
    )
    w = w[0, 0, 0]  # [M]
    feats = s[0, :, 0].T / w.clamp(min=1e-6)[:, None]  # [M,C]
    return feats, w


def visible_pixels(
    p_world: np.ndarray,  # [N,3]
    frame: Frame,
    tolerance_m: float,
) -> tuple[np.ndarray, np.ndarray]:  # -> indices [M] into p_world, pixels [M,2] (u, v)
    """The points whose nearest pixel in ``frame`` has a sensor depth within
    ``tolerance_m`` of the point's own depth (in the image, in front, not occluded)."""
    R, t = frame.T_world_cam[:3, :3], frame.T_world_cam[:3, 3]
    p_cam = (np.asarray(p_world, np.float64) - t) @ R
    z = p_cam[:, 2]
    ok = z > 1e-3
    uv = (p_cam[:, :2] / np.where(ok, z, 1.0)[:, None]) * np.diag(frame.K)[:2] + frame.K[:2, 2]
    u = np.floor(uv[:, 0] + 0.5).astype(np.int64)
    v = np.floor(uv[:, 1] + 0.5).astype(np.int64)
    ok &= (u >= 0) & (u < frame.width) & (v >= 0) & (v < frame.height)
    i = np.nonzero(ok)[0]
    d = frame.depth[v[i], u[i]]
    keep = (d > 0) & (np.abs(d - z[i]) < tolerance_m)
    i = i[keep]
    return i, np.stack([u[i], v[i]], 1)


@dataclass(frozen=True, eq=False)
class LiftedFeatures:
    """Per-Gaussian view-averaged reference features; a zero row = no view saw it validly."""

    object_features: torch.Tensor  # [N,C] unit rows (or zero)
    part_features: torch.Tensor  # [N,C] unit rows (or zero)
    object_views: torch.Tensor  # [N] int: views that gave an object feature
    part_views: torch.Tensor  # [N] int: views that gave a part feature


def lift_to_gaussians(
    means: torch.Tensor | np.ndarray,  # [N,3] world
    frames: Sequence[Frame],
    references: Sequence[ReferenceFeatures],  # one per frame, same order
    *,
    tolerance_m: float = 0.01,
    min_valid_weight: float = 0.5,
) -> LiftedFeatures:
    """Average, over ``frames``, the unit reference features at each Gaussian centre's pixel
    where the centre is visible (:func:`visible_pixels`) and at least ``min_valid_weight`` of
    the bilinear sample falls on valid cells."""
    if len(frames) != len(references):
        raise ValueError(
            f"lift_to_gaussians: {len(frames)} frames but {len(references)} reference maps"
        )
    p = np.asarray(torch.as_tensor(means).detach().cpu().numpy(), np.float64)
    n = len(p)
    dim = references[0].dim if references else 0
    acc = {"object": torch.zeros(n, dim), "part": torch.zeros(n, dim)}
    views = {"object": torch.zeros(n, dtype=torch.int64), "part": torch.zeros(n, dtype=torch.int64)}
    for f, ref in zip(frames, references, strict=True):
        idx, uv = visible_pixels(p, f, tolerance_m)
        if len(idx) == 0:
            continue
        for level, fmap, valid in (
            ("object", ref.object_map, ref.object_valid),
            ("part", ref.part_map, ref.part_valid),
        ):
            feats, w = sample_map_bilinear(fmap, valid, uv, (f.height, f.width))
            good = (w >= min_valid_weight).numpy()
            ii = torch.from_numpy(idx[good])
            acc[level].index_add_(0, ii, F.normalize(feats[torch.from_numpy(good)], dim=-1))
            views[level].index_add_(0, ii, torch.ones(len(ii), dtype=torch.int64))
    return LiftedFeatures(
        object_features=F.normalize(acc["object"], dim=-1),
        part_features=F.normalize(acc["part"], dim=-1),
        object_views=views["object"],
        part_views=views["part"],
    )


def _head_terms(head: torch.nn.Linear, targets: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """``Wᵀt`` [N,H], ``b·t`` [N] and :func:`~splat.features.distill.head_gram` of a head."""
    W, b = head.weight.detach(), head.bias.detach()
    return targets @ W, targets @ b, head_gram(head)


def lifted_loss(
    hidden: torch.Tensor,  # [M,H] decoder hidden layer of the fitted Gaussians
    terms: tuple[torch.Tensor, ...],  # _head_terms(head, targets) rows of those Gaussians
) -> torch.Tensor:  # -> [] mean(1 - cos(head(hidden), targets))
    """The fast form of :func:`lifted_loss_reference` (module docstring)."""
    a, c, gram = terms
    num = (hidden * a).sum(-1) + c
    return (1.0 - num * head_norm_sq(hidden, gram).clamp(min=1e-12).rsqrt()).mean()


def lifted_loss_reference(
    hidden: torch.Tensor,  # [M,H]
    head: torch.nn.Linear,
    targets: torch.Tensor,  # [M,C] unit rows
) -> torch.Tensor:  # -> []
    """Plain twin of :func:`lifted_loss`: decode, then the distillation's cosine loss."""
    return cosine_loss(head(hidden), targets, torch.ones(len(targets), dtype=torch.bool))


@dataclass(frozen=True)
class FitReport:
    gaussians_fitted: int  # Gaussians with an object feature from some view
    loss_before: float
    loss_after: float
    seconds: float


def fit_latents(
    latents: torch.Tensor,  # [N,D] initial (distilled) latents
    decoder: torch.nn.Module,  # splat.features.distill.FeatureDecoder, kept fixed
    lifted: LiftedFeatures,
    *,
    lambda_part: float = 0.5,
    steps: int = 200,
    lr: float = 0.01,
    progress: ProgressFn = no_progress,
) -> tuple[torch.Tensor, FitReport]:  # -> fitted latents [N,D] (a new tensor), report
    """Adam on the latents of the lifted Gaussians so that the decoder maps them onto their
    lifted features: ``L_obj + λ_part·L_part`` (the distillation's weighting); unseen
    Gaussians keep their latents."""
    t0 = time.perf_counter()
    dev = latents.device
    seen = (lifted.object_views > 0).to(dev)
    idx = torch.nonzero(seen).squeeze(1)
    out = latents.detach().clone()
    if len(idx) == 0 or steps <= 0:
        return out, FitReport(len(idx), float("nan"), float("nan"), time.perf_counter() - t0)
    z = out[idx].clone().requires_grad_(True)
    obj_terms = _head_terms(decoder.head("object"), lifted.object_features.to(dev)[idx])
    part_terms, part_rows = None, None
    if getattr(decoder, "has_part", False) and lambda_part > 0:
        part_rows = torch.nonzero(lifted.part_views.to(dev)[idx] > 0).squeeze(1)
        if len(part_rows):
            part_terms = _head_terms(
                decoder.head("part"), lifted.part_features.to(dev)[idx][part_rows]
            )
    opt = torch.optim.Adam([z], lr=lr)

    def loss_of(zz: torch.Tensor) -> torch.Tensor:
        h = decoder.hidden(zz)
        total = lifted_loss(h, obj_terms)
        if part_terms is not None:
            total = total + lambda_part * lifted_loss(h[part_rows], part_terms)
        return total

    # The decoder is shared by every Gaussian and stays as distilled: no gradients into it.
    params = list(decoder.parameters())
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        before = float("nan")
        for step in range(steps):
            loss = loss_of(z)
            if step == 0:
                before = float(loss.detach())
            opt.zero_grad()
            loss.backward()
            opt.step()
            if (step + 1) % 20 == 0 or step + 1 == steps:
                progress("lift", step + 1, steps)
        with torch.no_grad():
            after = float(loss_of(z))
    finally:
        for p, flag in zip(params, flags, strict=True):
            p.requires_grad_(flag)
    out[idx] = z.detach()
    return out, FitReport(len(idx), before, after, time.perf_counter() - t0)


def fit_decoder(
    latents: torch.Tensor,  # [N,D] latents (after fit_latents)
    decoder: torch.nn.Module,  # splat.features.distill.FeatureDecoder; not modified
    lifted: LiftedFeatures,
    *,
    lambda_part: float = 0.5,
    steps: int = 300,
    batch: int = 2048,
    lr: float = 0.01,
    decoder_lr: float = 1e-3,
    seed: int = 0,
    progress: ProgressFn = no_progress,
) -> tuple[torch.Tensor, torch.nn.Module, FitReport]:  # -> latents [N,D], decoder, report
    """Adam on the latents and the decoder's weights together, ``batch`` random Gaussians a
    step, with the loss ``L_obj + λ_part·L_part`` of each Gaussian's decoded features to its
    targets: the lifted features where a view saw it, else (per head) what ``decoder``
    decodes it to now. Returns new latents and a trained copy of ``decoder``; the inputs are
    left as they were (the copy's grad flags are the input's). ``loss_before``/``loss_after``
    are over all Gaussians."""
    import copy

    t0 = time.perf_counter()
    dev = latents.device
    n = latents.shape[0]
    dec = copy.deepcopy(decoder)
    if n == 0 or steps <= 0:
        return latents.detach().clone(), dec, FitReport(0, float("nan"), float("nan"), 0.0)
    has_part = bool(getattr(dec, "has_part", False)) and lambda_part > 0
    with torch.no_grad():
        obj0, part0 = dec(latents.detach())
    seen = (lifted.object_views > 0).to(dev)
    targets = {"object": torch.where(seen[:, None], lifted.object_features.to(dev), obj0)}
    if has_part:
        pseen = (lifted.part_views > 0).to(dev)
        targets["part"] = torch.where(pseen[:, None], lifted.part_features.to(dev), part0)

    def loss_of(zz: torch.Tensor, rows: torch.Tensor | slice) -> torch.Tensor:
        h = dec.hidden(zz)
        total = 1.0 - F.cosine_similarity(
            dec.object_head(h), targets["object"][rows], dim=-1, eps=1e-6
        )
        if has_part:
            cos = F.cosine_similarity(dec.part_head(h), targets["part"][rows], dim=-1, eps=1e-6)
            total = total + lambda_part * (1.0 - cos)
        return total.mean()

    z = latents.detach().clone().requires_grad_(True)
    weights = list(dec.parameters())
    for p in weights:
        p.requires_grad_(True)
    opt = torch.optim.Adam([{"params": [z], "lr": lr}, {"params": weights, "lr": decoder_lr}])
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        before = float(loss_of(z, slice(None)))
    for step in range(steps):
        rows = torch.randint(0, n, (min(batch, n),), generator=gen).to(dev)
        loss = loss_of(z[rows], rows)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 50 == 0 or step + 1 == steps:
            progress("lift decoder", step + 1, steps)
    for p, q in zip(weights, decoder.parameters(), strict=True):
        p.requires_grad_(q.requires_grad)  # as the decoder it was copied from
    with torch.no_grad():
        after = float(loss_of(z, slice(None)))
    return z.detach(), dec, FitReport(int(seen.sum()), before, after, time.perf_counter() - t0)
