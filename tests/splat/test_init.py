"""Initialisation from depth on synthetic frames of a textured plane at a known height."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from robot_io.frame import Frame
from robot_io.geometry import look_at
from splat.config import SplatConfig
from splat.init import initialise, voxel_fuse

PLANE_Z = 0.1


def plane_color(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth texture [...,3] in [0,1] on the plane (world x, y in metres)."""
    return np.stack(
        [
            0.5 + 0.4 * np.sin(12 * x),
            0.5 + 0.4 * np.cos(9 * y),
            0.5 + 0.3 * np.sin(7 * (x + y)),
        ],
        -1,
    )


def plane_frames(
    n: int = 6, width: int = 64, height: int = 48, z: float = PLANE_Z, radius: float = 0.15
) -> list[Frame]:
    """Frames of the plane z = ``z`` from cameras on a circle 0.5 m above it (ray-cast
    exactly, so the ground truth does not depend on any rasteriser)."""
    f = 0.9 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    frames = []
    for i in range(n):
        a = 2 * math.pi * i / n
        eye = np.array([radius * math.cos(a), radius * math.sin(a), z + 0.5])
        T = look_at(eye, np.array([0.0, 0.0, z]), up=np.array([0.0, 1.0, 0.0]))
        v, u = np.mgrid[0:height, 0:width].astype(np.float64)
        rays = np.stack([(u - K[0, 2]) / f, (v - K[1, 2]) / f, np.ones_like(u)], -1)
        d_world = rays @ T[:3, :3].T
        t = (z - eye[2]) / d_world[..., 2]  # ray parameter == camera depth (z_cam = 1)
        p = eye + t[..., None] * d_world
        rgb = (plane_color(p[..., 0], p[..., 1]) * 255).round().astype(np.uint8)
        frames.append(Frame(rgb=rgb, depth=t.astype(np.float32), K=K, T_world_cam=T, stamp=i))
    return frames


def test_means_on_plane_budget_colours_opacity() -> None:
    frames = plane_frames()
    cfg = SplatConfig(max_gaussians=800, init_stride=1, latent_dim=8)
    s = initialise(frames, cfg)
    assert 0 < len(s) <= 800
    assert len(s) > 400  # the voxel size adapts to use most of the budget
    assert torch.allclose(s.means[:, 2], torch.full((len(s),), PLANE_Z), atol=1e-4)
    assert torch.allclose(s.opacities, torch.full((len(s),), 0.1), atol=1e-6)
    assert torch.equal(s.quats, torch.tensor([1.0, 0, 0, 0]).expand(len(s), 4))
    assert s.latents.shape == (len(s), 8) and not s.latents.any()
    m = s.means.double().numpy()
    want = plane_color(m[:, 0], m[:, 1])
    assert np.abs(s.colors.numpy() - want).mean() < 0.03
    # Scales ~ spacing between neighbouring Gaussians (a few mm here).
    assert 1e-3 < float(s.scales.median()) < 3e-2


def test_random_init_fills_bbox() -> None:
    s = initialise(plane_frames(n=2), SplatConfig(init="random", max_gaussians=300))
    assert len(s) == 300
    assert float(s.means[:, 2].min()) >= PLANE_Z - 1e-4


def test_invalid_depth_errors() -> None:
    frames = plane_frames(n=2)
    empty = [Frame(f.rgb, np.zeros_like(f.depth), f.K, f.T_world_cam) for f in frames]
    with pytest.raises(ValueError, match="none of the 2 frames has valid depth"):
        initialise(empty)
    nan = [Frame(f.rgb, np.full_like(f.depth, np.nan), f.K, f.T_world_cam) for f in frames]
    with pytest.raises(ValueError, match="valid depth"):
        initialise(nan)
    with pytest.raises(ValueError, match="no frames"):
        initialise([])


def test_voxel_fuse_respects_budget() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, (20000, 3))
    q, c, voxel = voxel_fuse(p, np.zeros_like(p), 1000)
    assert len(q) <= 1000 and len(q) == len(c) and voxel > 0


def test_objects_above_the_plane_get_a_finer_grid() -> None:
    from splat.init import above_support, voxel_fuse_split

    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.5, 0.5, (60_000, 2)), np.zeros(60_000)]
    box = np.c_[rng.uniform(-0.05, 0.05, (20_000, 2)), rng.uniform(0.02, 0.1, 20_000)]
    tilt = np.array([[1, 0, 0], [0, 0.96, -0.28], [0, 0.28, 0.96]])  # a tilted "table"
    pts = np.concatenate([table, box]) @ tilt.T
    fine = above_support(pts, 0.005, up=tuple(tilt[:, 2]))
    assert fine[60_000:].all() and not fine[:60_000].any()
    cols = np.zeros_like(pts)
    p1, _, v1 = voxel_fuse(pts, cols, 3000)
    p2, _, v2 = voxel_fuse_split(pts, cols, fine, 3000, 0.5)
    assert len(p2) <= 3000 and len(p2) > 2000

    def n_box(p):
        return int((above_support(p, 0.005, up=tuple(tilt[:, 2]))).sum())

    # Half the voxel edge on the box: about four times the density there than on the table.
    assert n_box(p2) > 2.5 * n_box(p1) * (v1 / v2) ** 2
    cfg = SplatConfig(max_gaussians=500, init_stride=1, init_object_voxel_ratio=0.5)
    assert 0 < len(initialise(plane_frames(n=2), cfg)) <= 500  # a bare plane: one grid
    with pytest.raises(ValueError, match="init_object_voxel_ratio"):
        SplatConfig(init_object_voxel_ratio=0.0)
