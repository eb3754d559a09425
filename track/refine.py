"""Partial re-optimisation after an object moved (beyond the released code, which has none).

After the tracker moved an object's Gaussians, the scene is right about the object but wrong
around it: where the object stood, the surface under it was never seen (no Gaussians, so it
renders as a hole), and shading near it changed. Given frames of the scene after the move:

1. render the object's alpha before (the tracked motion undone) and after the move into each
   training frame; their dilated union is the region that changed;
2. inside that region, where the whole scene renders little alpha, back-project the new
   depth into new Gaussians (voxel-fused across frames);
3. re-optimise only the Gaussians whose centres project into a region (plus the new ones),
   with the loss restricted to the regions' pixels: ``splat.optimise.optimise(mask=...,
   pixel_masks=...)``. Everything else stays bit-exact.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from robot_io.frame import Frame
from robot_io.geometry import backproject, project_points
from splat.config import SplatConfig
from splat.optimise import OptimiseResult, optimise
from splat.render import render_object
from splat.scene import GaussianScene, rgb_to_sh_dc
from track.config import TrackConfig


@dataclass
class RefineReport:
    """What :func:`refine_after_move` did (the scene is updated in place)."""

    added: int  # new Gaussians from the new depth
    optimised: int  # Gaussians that were free to change (the new ones included)
    object_mask: torch.Tensor  # [N'] bool: the object's Gaussians in the grown scene
    changed_mask: torch.Tensor  # [N'] bool: the Gaussians that were free to change
    region_pixels: list[int]  # region size per training frame [px]
    seconds: dict[str, float]  # masks, add, optimise, total [s]
    optimisation: OptimiseResult | None


def _low_res(frame: Frame, max_width: int) -> tuple[int, int, float]:
    s = min(1.0, max_width / frame.width)
    return frame.width, frame.height, s


def region_masks(
    scene: GaussianScene,
    object_mask: torch.Tensor,  # [N] bool
    T_total: np.ndarray,  # [4,4] motion applied to the object since the frames' old state
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> tuple[list[np.ndarray], list[np.ndarray]]:  # regions [H,W] bool, scene alpha [H,W]
    """Per frame: the dilated union of the object's masks before and after the move, and
    the whole (moved) scene's alpha."""
    import cv2

    before = scene.subset(object_mask)
    before.apply_rigid(torch.as_tensor(np.linalg.inv(T_total), dtype=torch.float32))
    everything = torch.ones(len(scene), dtype=torch.bool, device=scene.device)
    regions, alphas = [], []
    k = 2 * config.refine.dilate_px + 1
    for f in frames:
        W, H, s = _low_res(f, config.refine.render_width_px)
        a_after, _ = render_object(scene, object_mask, f.K, f.T_world_cam, W, H, s)
        a_before, _ = render_object(
            before, torch.ones(len(before), dtype=torch.bool), f.K, f.T_world_cam, W, H, s
        )
        region = (a_after > config.mask_alpha) | (a_before > config.mask_alpha)
        region = cv2.dilate(region.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
        alpha, _ = render_object(scene, everything, f.K, f.T_world_cam, W, H, s)
        regions.append(region)
        alphas.append(alpha)
    return regions, alphas


def new_surface_points(
    frames: Sequence[Frame],
    regions: Sequence[np.ndarray],  # per frame [H,W] bool
    alphas: Sequence[np.ndarray],  # per frame [H,W] scene alpha
    config: TrackConfig = TrackConfig(),
    splat_config: SplatConfig = SplatConfig(),
) -> tuple[np.ndarray, np.ndarray]:  # points [M,3] world, colours [M,3] in [0,1]
    """Back-projected live depth where a region shows surface the scene does not cover."""
    from splat.init import voxel_fuse

    pts, cols = [], []
    for f, region, alpha in zip(frames, regions, alphas, strict=True):
        hole = region & (alpha < config.refine.new_alpha)
        valid = (f.depth >= splat_config.depth_min_m) & (f.depth <= splat_config.depth_max_m)
        depth = np.where(hole & valid, f.depth, 0.0)
        p, uv = backproject(depth, f.K, f.T_world_cam, config.refine.new_stride_px)
        pts.append(p)
        cols.append(f.rgb[uv[:, 1], uv[:, 0]].astype(np.float64) / 255.0)
    if not pts or sum(len(p) for p in pts) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    p, c = np.concatenate(pts), np.concatenate(cols)
    if len(p) > 1:
        p, c, _ = voxel_fuse(p, c, config.refine.max_new)
    return p, c


def _in_regions(
    means: np.ndarray,  # [N,3] world
    frames: Sequence[Frame],
    regions: Sequence[np.ndarray],  # [H,W] bool
) -> np.ndarray:  # [N] bool
    """Gaussians whose centre projects into the region of at least one frame."""
    hit = np.zeros(len(means), bool)
    for f, region in zip(frames, regions, strict=True):
        u, v, _, ok = project_points(means, f.K, f.T_world_cam, f.width, f.height)
        i = np.nonzero(ok)[0]
        hit[i[region[v[i], u[i]]]] = True
    return hit


def add_gaussians(
    scene: GaussianScene,
    points: np.ndarray,  # [M,3]
    colors: np.ndarray,  # [M,3] in [0,1]
    opacity: float,
    donors: torch.Tensor | None = None,  # [N] bool: whose latents the new ones copy
) -> None:
    """Append isotropic Gaussians (scale from their 3 nearest neighbours) in place; each
    copies the latent features of its nearest ``donors`` Gaussian, so queries still see the
    surface it belongs to (the revealed surface is usually what the object stood on)."""
    from scipy.spatial import cKDTree

    from splat.init import knn_log_scales

    m = len(points)
    if m == 0:
        return
    dev = scene.device
    log_s = knn_log_scales(points, 3)
    logit = math.log(opacity / (1 - opacity))
    means = torch.from_numpy(points.astype(np.float32)).to(dev)
    quats = torch.zeros(m, 4, device=dev)
    quats[:, 0] = 1
    latents = torch.zeros(m, scene.latent_dim, device=dev)
    pool = torch.ones(len(scene), dtype=torch.bool) if donors is None else donors.cpu()
    if scene.latent_dim and bool(pool.any()):
        idx_pool = torch.nonzero(pool).squeeze(1).numpy()
        _, nn = cKDTree(scene.means.detach().cpu().numpy()[idx_pool]).query(points)
        latents = scene.latents.detach()[torch.from_numpy(idx_pool[nn]).to(dev)].clone()
    add = {
        "means": means,
        "quats": quats,
        "log_scales": torch.from_numpy(np.repeat(log_s[:, None], 3, 1).astype(np.float32)).to(dev),
        "opacity_logits": torch.full((m,), logit, device=dev),
        "sh_dc": rgb_to_sh_dc(torch.from_numpy(colors.astype(np.float32))).to(dev),
        "latents": latents,
    }
    scene.set_params({k: torch.cat([v.detach(), add[k]]) for k, v in scene.params().items()})


def refine_after_move(
    scene: GaussianScene,
    object_mask: torch.Tensor,  # [N] bool: the moved object's Gaussians
    T_total: np.ndarray,  # [4,4] the motion the tracker applied to them
    frames: Sequence[Frame],  # posed RGB-D frames of the scene after the move
    config: TrackConfig = TrackConfig(),
    splat_config: SplatConfig = SplatConfig(),
    *,
    train_indices: Sequence[int] | None = None,
    seed: int = 0,
) -> RefineReport:
    """Fill the surface the move revealed and re-fit the changed region (module docstring)."""
    t0 = time.perf_counter()
    object_mask = torch.as_tensor(object_mask, device=scene.device)
    if object_mask.dtype != torch.bool or object_mask.shape != (len(scene),):
        raise ValueError(f"refine_after_move: object_mask must be bool [{len(scene)}]")
    train = list(range(len(frames))) if train_indices is None else list(train_indices)
    if not train:
        raise ValueError("refine_after_move: no training frames")
    train_frames = [frames[i] for i in train]
    regions_low, alphas_low = region_masks(scene, object_mask, T_total, train_frames, config)
    regions, alphas = [], []
    import cv2

    for f, r, a in zip(train_frames, regions_low, alphas_low, strict=True):
        regions.append(
            cv2.resize(r.astype(np.uint8), (f.width, f.height), interpolation=cv2.INTER_NEAREST) > 0
        )
        alphas.append(cv2.resize(a, (f.width, f.height), interpolation=cv2.INTER_LINEAR))
    t1 = time.perf_counter()
    p_new, c_new = new_surface_points(train_frames, regions, alphas, config, splat_config)
    n0 = len(scene)
    add_gaussians(scene, p_new, c_new, 0.5, donors=~object_mask)
    added = len(scene) - n0
    obj = torch.cat([object_mask, torch.zeros(added, dtype=torch.bool, device=scene.device)])
    hit = _in_regions(scene.means.detach().cpu().numpy().astype(np.float64), train_frames, regions)
    changed = torch.from_numpy(hit).to(scene.device)
    changed[n0:] = True
    t2 = time.perf_counter()
    result = None
    if config.refine.iterations > 0 and bool(changed.any()):
        pixel_masks: list[np.ndarray | None] = [None] * len(frames)
        for i, r in zip(train, regions, strict=True):
            pixel_masks[i] = r
        # Views that do not see the region would only spend steps on an empty loss.
        seen = [i for i, r in zip(train, regions, strict=True) if r.any()] or train
        cfg = splat_config.with_overrides(iterations=config.refine.iterations, densify=False)
        result = optimise(
            scene,
            frames,
            cfg,
            train_indices=seen,
            mask=changed,
            pixel_masks=pixel_masks,
            seed=seed,
        )
    t3 = time.perf_counter()
    return RefineReport(
        added=added,
        optimised=int(changed.sum()),
        object_mask=obj,
        changed_mask=changed,
        region_pixels=[int(r.sum()) for r in regions],
        seconds={
            "masks": round(t1 - t0, 3),
            "add": round(t2 - t1, 3),
            "optimise": round(t3 - t2, 3),
            "total": round(t3 - t0, 3),
        },
        optimisation=result,
    )
