"""EWA projection of 3-D Gaussians to screen-space ellipses (gsplat's pinhole math)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812 (torch's convention)
from torch import Tensor

from splat.raster.config import RasterConfig


def quat_to_rotmat(
    quats: Tensor,  # [N, 4] wxyz, any norm
) -> Tensor:  # [N, 3, 3]
    """Rotation matrices of (not necessarily unit) wxyz quaternions."""
    w, x, y, z = F.normalize(quats, dim=-1).unbind(-1)
    R = torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return R.reshape((*quats.shape[:-1], 3, 3))


def covariance_from_quat_scale(
    quats: Tensor,  # [N, 4] wxyz, any norm
    log_scales: Tensor,  # [N, 3]
) -> Tensor:  # [N, 3, 3]
    """World-frame covariance ``R diag(s²) Rᵀ`` of each Gaussian."""
    M = quat_to_rotmat(quats) * torch.exp(log_scales)[..., None, :]
    return M @ M.transpose(-1, -2)


def invert_se3(
    T: Tensor,  # [..., 4, 4] rigid transform
) -> Tensor:  # [..., 4, 4]
    """Inverse of a rigid transform without a general matrix inverse."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


@dataclass(frozen=True)
class Projected:
    """Screen-space Gaussians; rows where ``radii`` is 0 are culled and must be ignored."""

    means2d: Tensor  # [N, 2] pixels, (x right, y down), pixel centres at +0.5
    conics: Tensor  # [N, 3] inverse 2-D covariance (a, b, c): sigma = ½(a dx² + c dy²) + b dx dy
    depths: Tensor  # [N] camera-space z (metres)
    radii: Tensor  # [N, 2] int32 half-extent in pixels (x, y); 0 = culled


def project_gaussians(
    means: Tensor,  # [N, 3] world
    quats: Tensor,  # [N, 4] wxyz
    log_scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N] in (0, 1)
    K: Tensor,  # [3, 3]
    T_cam_world: Tensor,  # [4, 4]
    width: int,
    height: int,
    config: RasterConfig,
) -> Projected:
    """Differentiable EWA splatting (Zwicker et al.), culling and screen radii as in gsplat."""
    R = T_cam_world[:3, :3]
    t = T_cam_world[:3, 3]
    means_c = means @ R.T + t
    cov_c = R @ covariance_from_quat_scale(quats, log_scales) @ R.T

    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    x, y, z = means_c.unbind(-1)
    # A Gaussian far outside the frustum would get a huge Jacobian; gsplat clamps the
    # direction used for J to 1.3x the field of view and so do we, so both agree.
    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    lim_x_pos = (width - cx) / fx + 0.3 * tan_fovx
    lim_x_neg = cx / fx + 0.3 * tan_fovx
    lim_y_pos = (height - cy) / fy + 0.3 * tan_fovy
    lim_y_neg = cy / fy + 0.3 * tan_fovy
    # Culled rows (z <= near) still flow through the math; keep them finite.
    z_safe = torch.where(z > config.near, z, torch.full_like(z, config.near))
    rz = 1.0 / z_safe
    tx = z_safe * torch.minimum(torch.maximum(x * rz, -lim_x_neg), lim_x_pos)
    ty = z_safe * torch.minimum(torch.maximum(y * rz, -lim_y_neg), lim_y_pos)
    zero = torch.zeros_like(z)
    J = torch.stack(
        [fx * rz, zero, -fx * tx * rz * rz, zero, fy * rz, -fy * ty * rz * rz], dim=-1
    ).reshape(-1, 2, 3)
    cov2d = J @ cov_c @ J.transpose(-1, -2)
    means2d = torch.stack([fx * x * rz + cx, fy * y * rz + cy], dim=-1)

    c00 = cov2d[:, 0, 0] + config.eps2d
    c11 = cov2d[:, 1, 1] + config.eps2d
    c01 = 0.5 * (cov2d[:, 0, 1] + cov2d[:, 1, 0])
    det = c00 * c11 - c01 * c01
    det_safe = det.clamp(min=1e-10)
    conics = torch.stack([c11 / det_safe, -c01 / det_safe, c00 / det_safe], dim=-1)

    with torch.no_grad():
        radii = _screen_radii(means2d, c00, c11, det, z, opacities, width, height, config)
    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii)


def _screen_radii(
    means2d: Tensor,  # [N, 2]
    c00: Tensor,  # [N] dilated 2-D variance in x
    c11: Tensor,  # [N]
    det: Tensor,  # [N]
    z: Tensor,  # [N]
    opacities: Tensor,  # [N]
    width: int,
    height: int,
    config: RasterConfig,
) -> Tensor:  # [N, 2] int32
    thr = config.alpha_threshold
    # Beyond sqrt(2 ln(o / thr)) sigmas alpha is below the threshold everywhere, so the
    # opacity-aware extent loses nothing and saves pixels (arXiv 2402.00525 §B.2).
    o = opacities.clamp(min=thr)
    extend = torch.sqrt(2.0 * torch.log(o / thr)).clamp(max=config.extent_sigmas)
    rx = torch.ceil(extend * torch.sqrt(c00.clamp(min=0)))
    ry = torch.ceil(extend * torch.sqrt(c11.clamp(min=0)))
    if config.max_radius_px is not None:
        rx = rx.clamp(max=math.ceil(config.max_radius_px))
        ry = ry.clamp(max=math.ceil(config.max_radius_px))
    mx, my = means2d.unbind(-1)
    keep = (
        (det > 0)
        & (z >= config.near)
        & (z <= config.far)
        & (opacities >= thr)
        & (rx > 0)
        & (ry > 0)
        & (mx + rx > 0)
        & (mx - rx < width)
        & (my + ry > 0)
        & (my - ry < height)
        & torch.isfinite(mx)
        & torch.isfinite(my)
    )
    radii = torch.stack([rx, ry], dim=-1)
    radii = torch.where(keep[:, None], radii, torch.zeros_like(radii))
    return radii.to(torch.int32)
