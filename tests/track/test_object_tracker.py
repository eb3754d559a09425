"""The object tracker on a synthetic textured patch: a trusted step applies, garbage is
reported as lost and changes nothing."""

from __future__ import annotations

import math

import numpy as np
import torch

from robot_io.frame import Frame
from splat.raster import rasterize
from splat.scene import GaussianScene
from track.config import TrackConfig
from track.object_tracker import ObjectTracker

W, H = 160, 120
K = np.array([[150.0, 0, (W - 1) / 2], [0, 150.0, (H - 1) / 2], [0, 0, 1]])
CFG = TrackConfig(lk_levels=1, mask_scale=1.0)


def _scene() -> tuple[GaussianScene, torch.Tensor]:
    """A 20 cm textured square 0.5 m in front of the camera (the object) on a wall at 0.7 m."""
    g = torch.linspace(-0.1, 0.1, 50)
    yy, xx = torch.meshgrid(g, g, indexing="ij")
    obj = torch.stack([xx.ravel(), yy.ravel(), torch.full((2500,), 0.5)], 1)
    gw = torch.linspace(-0.4, 0.4, 60)
    yy, xx = torch.meshgrid(gw, gw * 0.75, indexing="ij")
    wall = torch.stack([yy.ravel(), xx.ravel(), torch.full((3600,), 0.7)], 1)
    means = torch.cat([obj, wall])
    gen = torch.Generator().manual_seed(0)
    n = len(means)
    scales = torch.cat([torch.full((2500, 3), 0.0025), torch.full((3600, 3), 0.009)])
    scene = GaussianScene(
        means,
        log_scales=scales.log(),
        opacity_logits=torch.full((n,), 4.0),
        colors=torch.rand(n, 3, generator=gen),
    )
    mask = torch.zeros(n, dtype=torch.bool)
    mask[:2500] = True
    return scene, mask


def _render(
    scene: GaussianScene,
    T_world_cam=None,
    camera: str = "cam",
    *,
    K: np.ndarray = K,
    W: int = W,
    H: int = H,
    stamp: float = 0.0,
) -> Frame:
    T = np.eye(4) if T_world_cam is None else T_world_cam
    out = rasterize(
        scene.means,
        scene.quats,
        scene.log_scales,
        scene.opacities,
        scene.colors,
        torch.as_tensor(K, dtype=torch.float32),
        torch.as_tensor(np.linalg.inv(T), dtype=torch.float32),
        W,
        H,
    )
    rgb = (out.rgb.clamp(0, 1) * 255).round().byte().numpy()
    return Frame(rgb, out.depth.numpy().astype(np.float32), K, T, stamp=stamp, camera=camera)


def test_a_consistent_move_is_applied_and_garbage_is_reported_lost():
    scene, mask = _scene()
    truth = scene.clone()
    tracker = ObjectTracker(scene, mask, CFG)
    sampled = tracker.start([_render(scene)])
    assert sampled["cam"] >= 50
    # Move the "real" object by 1 cm and 3° about the camera axis; render what is seen.
    T = np.eye(4)
    a = math.radians(3)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[:3, 3] = [0.01, 0.0, 0.0]
    truth.apply_rigid(torch.as_tensor(T, dtype=torch.float32), mask)
    st = tracker.step([_render(truth)])
    assert st.status == "ok", st.reason
    np.testing.assert_allclose(st.T_total, T, atol=2e-3)
    # The object's Gaussians moved with it, the wall's did not.
    assert (scene.means[mask] - truth.means[mask]).norm(dim=1).max() < 3e-3
    assert torch.equal(scene.means[~mask], truth.means[~mask])

    before = scene.means.clone()
    rng = np.random.default_rng(0)
    garbage = Frame(
        rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
        rng.uniform(0.2, 3.0, (H, W)).astype(np.float32),
        K,
        np.eye(4),
        camera="cam",
    )
    st = tracker.step([garbage])
    assert st.status == "lost" and st.reason
    assert np.array_equal(st.T_step, np.eye(4))
    assert torch.equal(scene.means, before), "a lost step must not move anything"
    assert tracker.lost_steps == 1


def test_rejects_an_empty_selection():
    import pytest

    scene, mask = _scene()
    with pytest.raises(ValueError, match="empty"):
        ObjectTracker(scene, torch.zeros_like(mask), CFG)


def test_keeps_the_camera_that_sees_the_object_best():
    """``max_cameras``: of a camera that sees the object and one that sees only the wall,
    the first is tracked (and only its frames are asked for); 0 keeps both."""
    from dataclasses import replace

    scene, mask = _scene()
    T_side = np.eye(4)
    T_side[:3, 3] = [0.25, 0.0, 0.0]  # the object is out of this camera's view
    frames = [_render(scene, T_side, "side"), _render(scene)]
    tracker = ObjectTracker(scene, mask, replace(CFG, max_cameras=1))
    sampled = tracker.start(frames)
    assert list(sampled) == ["cam"] and sampled["cam"] >= 50
    assert tracker.camera_names == ("cam",)
    assert tracker.step([_render(scene)]).status == "ok"
    both = ObjectTracker(scene, mask, replace(CFG, max_cameras=0))
    assert set(both.start(frames)) == {"side", "cam"}
