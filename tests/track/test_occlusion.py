"""Behind an occluder: the share of the object the cameras see, the recovery that holds the
pose rather than fit a sliver, and the prediction's velocity over several steps."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from tests.track.test_settle import (
    CFG,
    _cameras,
    _frame,
    _gaussian_scene,
    _mug,
    _rendered,
    _turn,
    _views,
)
from track.model import visible_fraction
from track.rigid import pose_error, transform


def _wall_between(camera: int = 0) -> np.ndarray:  # [M,3] a 20 x 20 cm plate
    """A plate half way from camera ``camera`` to the mug, facing the camera."""
    T = _cameras()[camera]
    eye, mug = T[:3, 3], np.array([0.5, 0.0, 0.04])
    c = 0.5 * (eye + mug)
    g = np.arange(-0.1, 0.1 + 1e-9, 0.001)  # under a pixel apart: no gaps in its depth
    a, b = np.meshgrid(g, g, indexing="ij")
    return c + a.reshape(-1, 1) * T[:3, 0] + b.reshape(-1, 1) * T[:3, 1]


def test_visible_fraction_counts_the_front_a_live_surface_hides():
    model = _mug()
    frames = _views(model, np.eye(4))
    assert visible_fraction(model, frames, CFG) > 0.8
    # The mug behind a plate in camera 0's view: that camera sees none of it.
    hidden = _frame(np.concatenate([model, _wall_between(0)]), _cameras()[0])
    assert visible_fraction(model, [hidden], CFG) < 0.05
    # With camera 1 clear, about half of the front (over both cameras) is seen.
    both = visible_fraction(model, [hidden, frames[1]], CFG)
    assert 0.2 < both < 0.8, both
    # In no image: nothing seen, not a division by zero.
    away = transform(_turn(0.0, shift=(5.0, 0.0, 0.0)), model)
    assert visible_fraction(away, frames, CFG) == 0.0


def _occluded(world, mask, shift, stamp, plate: bool) -> list:
    """Camera 0's view of ``world`` with the mug shifted, behind a plate if ``plate``."""
    frames = _rendered(_shifted(world, mask, shift), 0.0, mask, stamp)
    if plate:
        f = frames[0]
        wall = _frame(_wall_between(0), f.T_world_cam).depth
        d = np.where((wall > 0) & ((f.depth == 0) | (wall < f.depth)), wall, f.depth)
        frames[0] = replace(f, depth=d.astype(np.float32))
    return frames[:1]


def _shifted(world, mask, shift):
    moved = world.clone()
    T = np.eye(4)
    T[:3, 3] = shift
    moved.apply_rigid(torch.as_tensor(T, dtype=torch.float32), mask)
    return moved


def test_recovery_holds_the_pose_of_a_hidden_object_and_says_so():
    """A uniformly coloured mug (no 2-D points to track) moves 8 mm: in the clear the ICP
    recovery follows it; behind a plate the step is lost with the reason, and the pose and
    the Gaussians stay where they were."""
    from track.object_tracker import ObjectTracker

    shift = (0.008, 0.0, 0.0)
    cfg = replace(
        CFG, max_cameras=0, mask_scale=1.0, lk_levels=1, settle=replace(CFG.settle, search=False)
    )
    for plate in (False, True):
        scene, mask = _gaussian_scene()
        world = scene.clone()
        tracker = ObjectTracker(scene, mask, cfg)
        tracker.start(_rendered(world, 0.0, mask, stamp=0.0)[:1])
        before = scene.means[mask].clone()
        st = tracker.step(_occluded(world, mask, shift, 0.1, plate))
        if plate:
            assert st.status == "lost" and "occluded" in st.reason, st.reason
            np.testing.assert_array_equal(tracker.T_total, np.eye(4))
            assert torch.equal(scene.means[mask], before)
        else:
            assert st.status == "ok" and st.source == "icp", (st.status, st.reason)
            # At the mug's centre: a turn about its own axis is not seen on a plain mug.
            c = before.mean(0).numpy().astype(np.float64)
            c_est = transform(tracker.T_total, c[None])[0]
            assert np.linalg.norm(c_est - (c + shift)) < 0.004, c_est - c


def test_prediction_uses_the_mean_velocity_over_its_span():
    """Steps of 2°, 2°, 2° and then a noisy 8°: over a span of 4 the next step is predicted
    as their mean (3.5°), over a span of 1 as the last jump (8°)."""
    from track.object_tracker import ObjectTracker

    scene, mask = _gaussian_scene()
    centre = scene.means[mask].mean(0).numpy().astype(np.float64)
    angles = [0.0, 2.0, 4.0, 6.0, 14.0]
    for span, step_deg in ((4, 3.5), (1, 8.0)):
        tracker = ObjectTracker(
            scene.clone(), mask, replace(CFG, predict=replace(CFG.predict, span_steps=span))
        )
        applied = [(0.1 * k, k, _turn(a, centre)) for k, a in enumerate(angles)]
        tracker._applied = applied[-(span + 1) :]
        tracker.T_total = applied[-1][2]
        tracker.steps = len(angles) - 1
        # The clone's centre is the model's at rest; the turns are about it, so this holds.
        tracker.scene.apply_rigid(torch.as_tensor(tracker.T_total, dtype=torch.float32), mask)
        T_next = tracker.predict(0.1 * len(angles))
        _, deg = pose_error(T_next, _turn(angles[-1] + step_deg, centre))
        assert deg < 0.05, (span, deg)
