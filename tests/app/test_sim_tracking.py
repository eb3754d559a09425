"""In the simulator: a toy block pushed by 8 cm and turned by 30° is followed by the tracker
(one fixed 640x480 camera), its Gaussians move with it, and the partial re-optimisation
changes only the Gaussians around it. (Here, not in tests/track: the block is selected with
the track bench's ground-truth ``label_mask``.)"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from robot_io.sim.spec import ObjectSpec, SceneSpec

pytestmark = pytest.mark.sim

SPEC = SceneSpec(
    name="track-test",
    objects=(
        ObjectSpec("toy_block", "block", xy_m=(0.52, -0.08), yaw_deg=20.0),
        ObjectSpec("mug", "mug", xy_m=(0.40, 0.18), yaw_deg=-40.0),
    ),
)


@pytest.fixture(scope="module")
def world():
    from robot_io.sim.world import SimWorld

    with SimWorld(SPEC) as w:
        yield w


def _crop(frame, center, radius_m):
    """The frame with depth only within ``radius_m`` of ``center`` (a small, fast scene)."""
    from dataclasses import replace

    from robot_io.geometry import backproject

    p, uv = backproject(frame.depth, frame.K, frame.T_world_cam)
    far = np.linalg.norm(p[:, :2] - center[:2], axis=1) > radius_m
    depth = frame.depth.copy()
    depth[uv[far, 1], uv[far, 0]] = 0
    return replace(frame, depth=depth)


@pytest.fixture(scope="module")
def moved(world):
    """Scene of the block's surroundings, tracked through an 8 cm + 30° push."""
    from app.benches.track import label_mask
    from splat.config import SplatConfig
    from splat.init import initialise
    from track.config import TrackConfig
    from track.object_tracker import ObjectTracker

    T0 = world.object_pose("block")
    frames = [world.render(c) for c in ("left", "right")]
    cropped = [_crop(f, T0[:3, 3], 0.25) for f in frames]
    scene = initialise(cropped, SplatConfig(max_gaussians=6000, init_stride=1))
    mask = torch.from_numpy(label_mask(scene.means.numpy(), frames, "block"))
    assert mask.sum() > 50
    before = scene.clone()
    tracker = ObjectTracker(scene, mask, TrackConfig())
    assert tracker.start([world.render("left", labels=False)])["left"] >= 20
    steps, lost = 16, 0
    for _ in range(steps):
        a = math.radians(30 / steps)
        dT = np.eye(4)
        dT[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
        dT[:2, 3] = np.array([0.06, 0.053]) / steps  # 8 cm
        world.perturb("block", dT)
        st = tracker.step([world.render("left", labels=False)])
        lost += st.status == "lost"
    T1 = world.object_pose("block")
    return {
        "scene": scene,
        "before": before,
        "mask": mask,
        "tracker": tracker,
        "T0": T0,
        "T1": T1,
        "lost": lost,
    }


def test_block_push_is_tracked(moved):
    from track.rigid import pose_error

    T_est = moved["tracker"].T_total @ moved["T0"]
    dt, dr = pose_error(T_est, moved["T1"])
    assert np.linalg.norm(moved["T1"][:3, 3] - moved["T0"][:3, 3]) > 0.075
    assert dt <= 0.01 and dr <= 5.0, (dt, dr, moved["lost"])


def test_gaussians_move_with_the_block(moved):
    scene, before, mask = moved["scene"], moved["before"], moved["mask"]
    T_true = moved["T1"] @ np.linalg.inv(moved["T0"])  # world -> world motion of the block
    p0 = before.means[mask].numpy()
    want = p0 @ T_true[:3, :3].T + T_true[:3, 3]
    err = np.linalg.norm(scene.means[mask].numpy() - want, axis=1)
    assert np.median(err) < 0.01
    assert torch.equal(scene.means[~mask], before.means[~mask])
    assert torch.equal(scene.quats[~mask], before.quats[~mask])


def test_refine_only_changes_the_masked_gaussians(world, moved):
    from splat.config import SplatConfig
    from track.config import RefineConfig, TrackConfig
    from track.refine import refine_after_move

    scene = moved["scene"].clone()
    n0 = len(scene)
    old = scene.clone()
    frames = [world.render(c, labels=False) for c in ("left", "right")]
    rep = refine_after_move(
        scene,
        moved["mask"],
        moved["tracker"].T_total,
        frames,
        TrackConfig(refine=RefineConfig(iterations=20, render_width_px=80)),
        SplatConfig(train_max_width=64),
    )
    assert rep.added > 0, "the table under the block's old place was never seen"
    assert len(scene) == n0 + rep.added == len(rep.object_mask) == len(rep.changed_mask)
    assert rep.changed_mask[n0:].all() and not rep.object_mask[n0:].any()
    keep = ~rep.changed_mask[:n0]
    assert 0 < int((~keep).sum()) < n0
    for name, t in old.params().items():
        assert torch.equal(scene.params()[name][:n0][keep], t[keep]), name
    changed = rep.changed_mask[:n0]
    assert not torch.equal(scene.sh_dc[:n0][changed], old.sh_dc[changed])
