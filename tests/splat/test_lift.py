"""Feature lifting onto Gaussians and the latent fit (splat.features.lift)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Labels
from robot_io.geometry import backproject
from splat.build import build_scene
from splat.config import SplatConfig
from splat.features.distill import FeatureConfig, FeatureDecoder
from splat.features.lift import (
    LiftedFeatures,
    _head_terms,
    fit_decoder,
    fit_latents,
    lift_to_gaussians,
    lifted_loss,
    lifted_loss_reference,
    visible_pixels,
)
from splat.features.sim_labels import SimLabelFeatures
from tests.splat.feature_fakes import HashTextEncoder
from tests.splat.test_init import PLANE_Z, plane_frames


def world_labelled(frame):
    """``frame`` labelled in world coordinates: x < 0 is a "mug", the rest "table"."""
    p, uv = backproject(frame.depth, frame.K, frame.T_world_cam, 1)
    obj = np.ones((frame.height, frame.width), np.int32)
    obj[uv[:, 1], uv[:, 0]] = np.where(p[:, 0] < 0, 2, 1)
    labels = Labels(
        object_ids=obj,
        part_ids=obj.copy(),
        object_names=("background", "table", "mug"),
        part_names=("background", "table/top", "mug/handle"),
    )
    return dataclasses.replace(frame, labels=labels)


def test_lifted_loss_matches_its_reference_in_value_and_gradient() -> None:
    torch.manual_seed(0)
    head = torch.nn.Linear(12, 20)
    h1 = torch.rand(50, 12).requires_grad_(True)
    h2 = h1.detach().clone().requires_grad_(True)
    t = F.normalize(torch.randn(50, 20), dim=-1)
    fast = lifted_loss(h1, _head_terms(head, t))
    ref = lifted_loss_reference(h2, head, t)
    assert float(fast.detach()) == pytest.approx(float(ref.detach()), rel=1e-5)
    fast.backward()
    ref.backward()
    assert torch.allclose(h1.grad, h2.grad, atol=1e-6)
    with torch.no_grad():
        assert float(lifted_loss(h1, _head_terms(head, F.normalize(head(h1), dim=-1)))) < 1e-5


def test_visible_pixels_drop_occluded_behind_and_outside_points() -> None:
    f = plane_frames(n=1, width=32, height=24)[0]
    p, uv = backproject(f.depth, f.K, f.T_world_cam, 1)
    on = p[[0, 100, 300]]
    behind = on + np.array([0.0, 0.0, -0.05])  # under the plane, seen through it
    eye = f.T_world_cam[:3, 3]
    back = eye + (eye - on[0])  # behind the camera
    far_out = np.array([[5.0, 5.0, PLANE_Z]])  # outside the image
    idx, pix = visible_pixels(np.concatenate([on, behind, [back], far_out]), f, 0.01)
    assert idx.tolist() == [0, 1, 2]
    assert np.array_equal(pix, uv[[0, 100, 300]])


def test_lift_averages_the_views_that_see_each_gaussian() -> None:
    # 128 px wide: a 14-px reference cell spans about 6 cm of the plane.
    frames = [world_labelled(f) for f in plane_frames(n=4, width=128, height=96)]
    enc = HashTextEncoder(16)
    src = SimLabelFeatures(encoder=enc)
    refs = [src.compute(f) for f in frames]
    means = np.array(
        [
            [-0.12, 0.0, PLANE_Z],  # inside the mug half
            [0.12, 0.01, PLANE_Z],  # inside the table half
            [-0.12, 0.0, PLANE_Z - 0.1],  # under the plane: no view sees it
        ]
    )
    lifted = lift_to_gaussians(means, frames, refs, tolerance_m=0.01)
    mug, table = F.normalize(enc.encode(["mug", "table"]), dim=-1)
    assert lifted.object_views.tolist()[:2] == [4, 4] and lifted.object_views[2] == 0
    assert float(lifted.object_features[0] @ mug) > 0.99
    assert float(lifted.object_features[1] @ table) > 0.99
    assert not lifted.object_features[2].any() and not lifted.part_features[2].any()
    with pytest.raises(ValueError, match="2 frames but 1 reference"):
        lift_to_gaussians(means, frames[:2], refs[:1])


def test_fit_puts_seen_latents_on_their_features_and_leaves_the_rest() -> None:
    torch.manual_seed(1)
    dec = FeatureDecoder(6, 24, hidden=32)
    n = 200
    goal = torch.randn(n, 6)  # reachable targets: what the decoder makes of other latents
    with torch.no_grad():
        obj, part = dec(goal)
    seen = torch.arange(n) % 4 != 0
    lifted = LiftedFeatures(
        object_features=F.normalize(obj, dim=-1) * seen[:, None],
        part_features=F.normalize(part, dim=-1) * seen[:, None],
        object_views=seen.long() * 3,
        part_views=seen.long() * 3,
    )
    start = torch.randn(n, 6) * 0.1
    before = [p.detach().clone() for p in dec.parameters()]
    fitted, rep = fit_latents(start, dec, lifted, steps=300, lr=0.05)
    assert rep.gaussians_fitted == int(seen.sum())
    assert rep.loss_after < 0.2 * rep.loss_before
    with torch.no_grad():
        cos = F.cosine_similarity(dec(fitted[seen])[0], obj[seen], dim=-1)
    assert float(cos.median()) > 0.95
    assert torch.equal(fitted[~seen], start[~seen])  # unseen Gaussians keep their latents
    assert all(torch.equal(a, b) for a, b in zip(before, dec.parameters(), strict=True))
    assert all(p.requires_grad for p in dec.parameters())  # flags restored


def test_build_lifts_features_unless_turned_off() -> None:
    frames = [world_labelled(f) for f in plane_frames(n=5, width=48, height=36)]
    cfg = SplatConfig(max_gaussians=200, iterations=5, train_max_width=24, heldout_every=5)
    src = SimLabelFeatures(encoder=HashTextEncoder(16))
    on = build_scene(frames, cfg, features=src, feature_config=FeatureConfig(lift_steps=50))
    off = build_scene(frames, cfg, features=src, feature_config=FeatureConfig(lift=False))
    lift = on.report["features"]["lift"]
    assert lift["gaussians_fitted"] > 0.5 * len(on.scene)
    assert lift["loss_after"] < lift["loss_before"]
    assert lift["decoder"]["loss_after"] < lift["decoder"]["loss_before"]  # second stage ran
    assert on.report["seconds"]["lift"] > 0
    assert off.report["features"]["lift"] is None and off.report["seconds"]["lift"] == 0.0
    # Same seed, same optimisation: only the lifted latents differ.
    assert torch.equal(on.scene.means, off.scene.means)
    assert not torch.equal(on.scene.latents, off.scene.latents)
    with pytest.raises(ValueError, match="lift_tolerance_m"):
        FeatureConfig(lift_tolerance_m=0.0)
    with pytest.raises(ValueError, match="lift_decoder_batch"):
        FeatureConfig(lift_decoder_batch=0)
    # Without the second stage the build keeps the distilled decoder.
    kept = build_scene(
        frames, cfg, features=src, feature_config=FeatureConfig(lift_steps=50, lift_decoder_steps=0)
    )
    assert "decoder" not in kept.report["features"]["lift"]
    assert all(
        torch.equal(a, b)
        for a, b in zip(
            kept.scene.decoder.parameters(), off.scene.decoder.parameters(), strict=True
        )
    )


def test_decoder_fit_reaches_a_word_the_distilled_decoder_cannot_say() -> None:
    # The object head's output has no component along axis 0, so no latent decodes near the
    # "block" target e_0: the latent fit is stuck at cosine 0, the decoder fit is not.
    torch.manual_seed(2)
    dec = FeatureDecoder(6, 24, hidden=16)
    with torch.no_grad():
        dec.object_head.weight[0] = 0.0
        dec.object_head.bias[0] = 0.0
    n, small = 300, 12
    goal = torch.randn(n, 6)
    with torch.no_grad():
        obj, part = dec(goal)
    block = torch.zeros(n, dtype=torch.bool)
    block[:small] = True
    e0 = torch.zeros(24)
    e0[0] = 1.0
    obj_t = torch.where(block[:, None], e0, F.normalize(obj, dim=-1))
    seen = torch.arange(n) % 5 != 4  # every fifth Gaussian unseen (none of the block's)
    seen[:small] = True
    lifted = LiftedFeatures(
        object_features=obj_t * seen[:, None],
        part_features=F.normalize(part, dim=-1) * seen[:, None],
        object_views=seen.long() * 2,
        part_views=seen.long() * 2,
    )
    start = torch.randn(n, 6) * 0.1
    stuck, _ = fit_latents(start, dec, lifted, steps=200, lr=0.05)
    with torch.no_grad():
        assert float(F.cosine_similarity(dec(stuck[block])[0], e0[None], dim=-1).max()) < 1e-4
        before_unseen = dec(stuck[~seen])
    params = [p.detach().clone() for p in dec.parameters()]
    stuck_copy = stuck.clone()
    z, dec2, rep = fit_decoder(stuck, dec, lifted, steps=400, batch=128, lr=0.05, decoder_lr=0.01)
    with torch.no_grad():
        cos_block = F.cosine_similarity(dec2(z[block])[0], e0[None], dim=-1)
        cos_rest = F.cosine_similarity(dec2(z[seen & ~block])[0], obj_t[seen & ~block], dim=-1)
        after_unseen = dec2(z[~seen])
    assert float(cos_block.median()) > 0.95, cos_block  # from 0: the word is reachable now
    assert float(cos_rest.median()) > 0.95
    # What no view saw decodes as before, through the new decoder, in both heads.
    for a, b in zip(before_unseen, after_unseen, strict=True):
        assert float(F.cosine_similarity(a, b, dim=-1).min()) > 0.95
    assert rep.gaussians_fitted == int(seen.sum()) and rep.loss_after < 0.5 * rep.loss_before
    # The inputs are left alone; the copy keeps their grad flags.
    assert torch.equal(stuck, stuck_copy)
    assert all(torch.equal(a, b) for a, b in zip(params, dec.parameters(), strict=True))
    assert dec2 is not dec and all(p.requires_grad for p in dec2.parameters())
    # No steps: the latents and an unchanged copy of the decoder.
    z0, dec0, _ = fit_decoder(stuck, dec, lifted, steps=0)
    assert torch.equal(z0, stuck)
    assert all(torch.equal(a, b) for a, b in zip(dec0.parameters(), dec.parameters(), strict=True))
