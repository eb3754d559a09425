"""Rendering a subset of a scene's Gaussians into a camera at a reduced resolution.

Pure functions (nothing is kept between calls), used by the tracker (:mod:`track`): the
object's silhouette and depth in a tracking camera, and its surface seen from virtual
cameras around it.
"""

from __future__ import annotations

import numpy as np
import torch

from splat.scene import GaussianScene


def camera_scaled(K: np.ndarray, sx: float, sy: float) -> np.ndarray:  # [3,3] -> [3,3]
    """Intrinsics of an image resized by (sx, sy), OpenCV pixel centres."""
    K = np.asarray(K, np.float64).copy()
    K[0, 0] *= sx
    K[1, 1] *= sy
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K


def render_object(
    scene: GaussianScene,
    mask: torch.Tensor,  # [N] bool: the object's Gaussians
    K: np.ndarray,  # [3,3]
    T_world_cam: np.ndarray,  # [4,4]
    width: int,
    height: int,
    scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:  # alpha [H,W] float32, depth [H,W] float32 [m]
    """Alpha and depth of the masked Gaussians alone, rendered at ``scale`` of the frame
    size and resized back to ``width`` x ``height``."""
    import cv2

    from splat.raster import rasterize

    w, h = max(8, round(width * scale)), max(8, round(height * scale))
    Ks = camera_scaled(K, w / width, h / height)  # [3,3]
    sel = torch.as_tensor(mask, device=scene.device)  # [N] bool
    if not bool(sel.any()):
        z = np.zeros((height, width), np.float32)
        return z, z.copy()
    T_cam_world = torch.as_tensor(np.linalg.inv(T_world_cam), dtype=torch.float32)  # [4,4]
    with torch.no_grad():
        out = rasterize(
            scene.means[sel].detach(),
            scene.quats[sel].detach(),
            scene.log_scales[sel].detach(),
            scene.opacities[sel].detach(),
            scene.colors[sel].detach(),
            torch.as_tensor(Ks, dtype=torch.float32),
            T_cam_world,
            w,
            h,
        )
    alpha = out.alpha.cpu().numpy().astype(np.float32)  # [h,w]
    depth = out.depth.cpu().numpy().astype(np.float32)  # [h,w]
    if (w, h) != (width, height):
        alpha = cv2.resize(alpha, (width, height), interpolation=cv2.INTER_LINEAR)
        depth = cv2.resize(depth, (width, height), interpolation=cv2.INTER_NEAREST)
    return alpha, depth
