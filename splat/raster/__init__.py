"""Differentiable Gaussian rasteriser: colour, expected depth, N-D features and alpha.

One entry point, :func:`rasterize`, with interchangeable backends:

- ``"torch"``: pure PyTorch, any device, the default without CUDA. EWA projection by
  autograd, then per-pixel binning and front-to-back compositing with a hand-written
  backward (``pairs.py``, ``composite.py``).
- ``"gsplat"``: gsplat's CUDA kernels (imported lazily; needs CUDA tensors).
- ``"numba"``: the torch backend's maths as compiled CPU kernels (``numba_backend.py``),
  several times faster; the default on CPU when numba imports. Without camera gradients
  the whole render is one step (``render_numba``).
- ``"reference"``: brute force over every pixel and Gaussian, for tests on tiny images.

All of them follow gsplat 1.5's semantics (pixel centres at +0.5, eps2d low-pass, alpha
threshold, alpha clamp, exclusive transmittance stop), so they agree to rounding.

Depth is gsplat's "ED": the *expected* camera-space z, ``sum_i w_i z_i / sum_i w_i`` with
``w_i`` the compositing weights, i.e. normalised by the accumulated alpha (and 0 where
nothing was hit). Multiply by ``alpha`` to get the un-normalised ("D") depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from splat.raster.composite import composite
from splat.raster.config import RasterConfig
from splat.raster.gsplat_backend import gsplat_unavailable_reason, render_gsplat
from splat.raster.numba_backend import (
    composite_numba,
    numba_unavailable_reason,
    project_numba,
    render_numba,
)
from splat.raster.pairs import build_pairs
from splat.raster.project import (
    Projected,
    covariance_from_quat_scale,
    invert_se3,
    project_gaussians,
    quat_to_rotmat,
)
from splat.raster.reference import composite_reference

BACKENDS = ("auto", "torch", "numba", "gsplat", "reference")


@dataclass(frozen=True)
class RenderOutput:
    """One rendered view."""

    rgb: Tensor  # [H, W, 3] composited colour over ``background`` (black if none)
    depth: Tensor  # [H, W] expected z in metres, normalised by alpha; 0 where alpha == 0
    features: Tensor | None  # [H, W, D] composited features over 0, None if none given
    alpha: Tensor  # [H, W] accumulated opacity, 1 - final transmittance
    radii: Tensor  # [N, 2] int32 screen half-extent (x, y) in pixels; 0 = not drawn
    backend: str  # the backend that actually rendered ("torch", "numba", "gsplat", "reference")


def rasterize(
    means: Tensor,  # [N, 3] world
    quats: Tensor,  # [N, 4] wxyz, any norm
    log_scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N] in [0, 1] (apply the sigmoid first)
    colors: Tensor,  # [N, 3]
    K: Tensor,  # [3, 3] pinhole, OpenCV (x right, y down, z forward)
    T_cam_world: Tensor,  # [4, 4] world -> camera (a viewmat)
    width: int,
    height: int,
    *,
    features: Tensor | None = None,  # [N, D]
    backend: str = "auto",
    near: float | None = None,
    far: float | None = None,
    background: Tensor | None = None,  # [3]
    config: RasterConfig | None = None,
) -> RenderOutput:
    """Render Gaussians into one pinhole camera; differentiable in every Gaussian input.

    ``near``/``far`` (metres) override ``config.near``/``config.far`` when given.
    ``backend="auto"`` picks gsplat for CUDA tensors when it imports, numba for CPU
    tensors when it imports, else torch.
    Raises ValueError naming the argument on bad shapes, non-finite values or sizes.
    """
    config = config if config is not None else RasterConfig()
    if near is not None or far is not None:
        config = RasterConfig(
            **{
                **config.__dict__,
                "near": config.near if near is None else near,
                "far": config.far if far is None else far,
            }
        )
    K, T_cam_world, background = _check_inputs(
        means,
        quats,
        log_scales,
        opacities,
        colors,
        K,
        T_cam_world,
        width,
        height,
        features,
        background,
    )
    backend = choose_backend(backend, means.device)
    D = 0 if features is None else features.shape[1]
    camera_grad = K.requires_grad or T_cam_world.requires_grad
    if backend == "numba" and not camera_grad and means.dtype in (torch.float32, torch.float64):
        gaussians = (means, quats, log_scales, opacities, colors, features)
        rgb, depth, feats, alpha, radii = render_numba(
            *gaussians, background, K, T_cam_world, width, height, config
        )
        return RenderOutput(
            rgb=rgb,
            depth=depth,
            features=feats if features is not None else None,
            alpha=alpha,
            radii=radii,
            backend=backend,
        )
    channels = colors if features is None else torch.cat([colors, features], dim=-1)

    if backend == "gsplat":
        bg = None
        if background is not None:
            bg = torch.cat([background, background.new_zeros(D)])
        out, depth, alpha, radii = render_gsplat(
            means,
            quats,
            log_scales,
            opacities,
            channels,
            K,
            T_cam_world,
            width,
            height,
            config,
            bg,
        )
        return RenderOutput(
            rgb=out[..., :3],
            depth=depth,
            features=out[..., 3:] if features is not None else None,
            alpha=alpha,
            radii=radii,
            backend=backend,
        )

    # The compiled projection has no camera gradients: keep autograd's when they are needed.
    project = project_numba if backend == "numba" and not camera_grad else project_gaussians
    proj = project(means, quats, log_scales, opacities, K, T_cam_world, width, height, config)
    # Depth is one more composited channel (as gsplat's RGB+ED), over a background of 0.
    channels = torch.cat([channels[:, :3], proj.depths[:, None], channels[:, 3:]], dim=-1)
    bg = None
    if background is not None:
        bg = torch.cat([background, background.new_zeros(1 + D)])
    if backend == "reference":
        out, alpha = composite_reference(proj, opacities, channels, width, height, config, bg)
        out = out.reshape(-1, 4 + D)
        alpha = alpha.reshape(-1)
    elif backend == "numba":
        out, alpha = composite_numba(proj, opacities, channels, width, height, config, bg)
    else:
        out, alpha = _composite_torch(proj, opacities, channels, width, height, config, bg)
    depth = out[:, 3] / alpha.clamp(min=1e-10)
    if (
        out.shape[0]
        and not out.requires_grad
        and _any_requires_grad(means, quats, log_scales, opacities, colors, features)
    ):
        # Nothing visible: keep the result on the graph so callers' backward() still runs.
        anchor = sum(t.sum() for t in (means, quats, log_scales, opacities, colors)) * 0.0
        out = out + anchor
    H, W = height, width
    return RenderOutput(
        rgb=out[:, :3].reshape(H, W, 3),
        depth=depth.reshape(H, W),
        features=out[:, 4:].reshape(H, W, D) if features is not None else None,
        alpha=alpha.reshape(H, W),
        radii=proj.radii,
        backend=backend,
    )


def warm_up(*, features: int = 2, backward: bool = False) -> RenderOutput:
    """Render one 8×8 view of a few Gaussians on the CPU, so that the compiled kernels
    (numba's, loaded from its cache on first use) are ready before a timed or interactive
    call; ``features`` channels, as the caller will render them (the grasp sampler: 2).
    ``backward``: also back-propagate through it, for the optimiser's kernels."""
    k = 4
    means = torch.zeros(k, 3)
    means[:, 0] = torch.linspace(-0.05, 0.05, k)  # in front of the camera, 1 m away
    means[:, 2] = 1.0
    K = torch.tensor([[8.0, 0.0, 4.0], [0.0, 8.0, 4.0], [0.0, 0.0, 1.0]])
    inputs = [
        means,
        torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(k, 1),
        torch.full((k, 3), -3.0),
        torch.full((k,), 0.5),
        torch.zeros(k, 3),
        torch.zeros(k, features) if features else None,
    ]
    for t in inputs:
        if t is not None:
            t.requires_grad_(backward)
    *gaussians, feats = inputs
    out = rasterize(*gaussians, K, torch.eye(4), 8, 8, features=feats)
    if backward:
        loss = out.rgb.sum() + out.depth.sum() + out.alpha.sum()
        (loss + (out.features.sum() if out.features is not None else 0)).backward()
    return out


def _composite_torch(
    proj: Projected,
    opacities: Tensor,  # [N]
    channels: Tensor,  # [N, C]
    width: int,
    height: int,
    config: RasterConfig,
    background: Tensor | None,  # [C]
) -> tuple[Tensor, Tensor]:  # [P, C], [P]
    n_pix = width * height
    pairs = build_pairs(proj, opacities, width, height, config)
    if pairs.order.numel() == 0:
        C = channels.shape[1]
        out = channels.new_zeros(n_pix, C)
        if background is not None:
            out = out + background
        return out, channels.new_zeros(n_pix)
    order = pairs.order
    params = torch.cat([proj.means2d, proj.conics, opacities[:, None]], dim=-1)[order]
    return composite(params, channels[order], background, pairs, n_pix, config)


def _any_requires_grad(*tensors: Tensor | None) -> bool:
    return any(t is not None and t.requires_grad for t in tensors)


def choose_backend(backend: str = "auto", device: torch.device | str = "cpu") -> str:
    """The backend ``rasterize`` will use for ``backend`` on ``device`` (resolves "auto")."""
    device = torch.device(device)
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        if gsplat_unavailable_reason(device) is None:
            return "gsplat"
        if device.type == "cpu" and numba_unavailable_reason() is None:
            return "numba"
        return "torch"
    if backend == "numba":
        reason = numba_unavailable_reason()
        if reason is None and device.type != "cpu":
            reason = f"numba needs CPU tensors (got device {device})"
        if reason is not None:
            raise ValueError(f"backend='numba' is unavailable: {reason}; use backend='torch'")
    if backend == "gsplat":
        reason = gsplat_unavailable_reason(device)
        if reason is not None:
            raise ValueError(f"backend='gsplat' is unavailable: {reason}; use backend='torch'")
    return backend


def _check_inputs(
    means: Tensor,
    quats: Tensor,
    log_scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    K: Tensor,
    T_cam_world: Tensor,
    width: int,
    height: int,
    features: Tensor | None,
    background: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor | None]:
    for name, size in (("width", width), ("height", height)):
        if isinstance(size, bool) or not isinstance(size, int) or size <= 0:
            raise ValueError(f"{name} must be a positive int, got {size!r}")
    if not isinstance(means, Tensor) or means.dim() != 2 or means.shape[1] != 3:
        raise ValueError(f"means must be a [N, 3] tensor, got {_shape(means)}")
    if not means.is_floating_point():
        raise ValueError(f"means must be floating point, got {means.dtype}")
    N = means.shape[0]
    expected = {
        "quats": (quats, (N, 4)),
        "log_scales": (log_scales, (N, 3)),
        "opacities": (opacities, (N,)),
        "colors": (colors, (N, 3)),
    }
    if features is not None:
        if not isinstance(features, Tensor) or features.dim() != 2:
            raise ValueError(f"features must be a [N, D] tensor, got {_shape(features)}")
        expected["features"] = (features, (N, features.shape[1]))
    for name, (t, shape) in expected.items():
        if not isinstance(t, Tensor) or tuple(t.shape) != shape:
            raise ValueError(f"{name} must have shape {list(shape)} (N={N}), got {_shape(t)}")
        if t.dtype != means.dtype or t.device != means.device:
            raise ValueError(
                f"{name} must match means' dtype and device ({means.dtype}, {means.device}), "
                f"got ({t.dtype}, {t.device})"
            )
    # Cameras often carry numpy intrinsics and poses; accept any array-like there.
    if not isinstance(K, Tensor) and hasattr(K, "shape"):
        K = torch.as_tensor(K)
    if not isinstance(T_cam_world, Tensor) and hasattr(T_cam_world, "shape"):
        T_cam_world = torch.as_tensor(T_cam_world)
    if not isinstance(K, Tensor) or tuple(K.shape) != (3, 3):
        raise ValueError(f"K must be a [3, 3] intrinsics matrix, got {_shape(K)}")
    if not isinstance(T_cam_world, Tensor) or tuple(T_cam_world.shape) != (4, 4):
        raise ValueError(f"T_cam_world must be a [4, 4] transform, got {_shape(T_cam_world)}")
    K = K.to(means)
    T_cam_world = T_cam_world.to(means)
    if background is not None:
        if not isinstance(background, Tensor) or tuple(background.shape) != (3,):
            raise ValueError(f"background must be a [3] tensor, got {_shape(background)}")
        background = background.to(means)
    named = {"means": means, "K": K, "T_cam_world": T_cam_world, "background": background}
    named.update({name: t for name, (t, _) in expected.items()})
    for name, t in named.items():
        if t is not None and t.numel() and not _all_finite(t):
            raise ValueError(f"{name} contains non-finite values (nan or inf)")
    if N and not _all_within(opacities, 0.0, 1.0):
        raise ValueError("opacities must lie in [0, 1]; apply torch.sigmoid to logits first")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must have positive focal lengths, got fx={K[0, 0]}, fy={K[1, 1]}")
    return K, T_cam_world, background


# numpy for CPU checks: a torch reduction wakes its thread pool, which on busy cores costs
# a scheduler tick per call, more than the check itself.
def _all_finite(t: Tensor) -> bool:
    if t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64):
        return bool(np.isfinite(t.detach().numpy()).all())
    return bool(torch.isfinite(t).all())


def _all_within(t: Tensor, lo: float, hi: float) -> bool:
    if t.device.type == "cpu" and t.dtype in (torch.float32, torch.float64):
        a = t.detach().numpy()
        return bool(((a >= lo) & (a <= hi)).all())
    return bool(((t >= lo) & (t <= hi)).all())


def _shape(t: object) -> str:
    return f"shape {list(t.shape)}" if isinstance(t, Tensor) else type(t).__name__


__all__ = [
    "BACKENDS",
    "Projected",
    "RasterConfig",
    "RenderOutput",
    "choose_backend",
    "covariance_from_quat_scale",
    "invert_se3",
    "project_gaussians",
    "quat_to_rotmat",
    "rasterize",
    "warm_up",
]
