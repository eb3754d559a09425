"""Feature distillation: decoder, cosine loss, the optimise hook and the build integration."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from splat.build import build_scene
from splat.config import SplatConfig
from splat.features.distill import (
    FeatureConfig,
    FeatureDecoder,
    cosine_loss,
    make_feature_loss,
    prepare_distillation,
    resize_reference,
)
from splat.features.sim_labels import SimLabelFeatures
from splat.ground_truth import scene_ground_truth
from splat.init import initialise
from splat.optimise import optimise, prepare_view, render_view
from splat.ply import load_scene, save_scene
from tests.splat.feature_fakes import HashTextEncoder, labelled
from tests.splat.test_init import plane_frames


def frames(n: int = 4):
    return [labelled(f) for f in plane_frames(n=n, width=48, height=36)]


def test_cosine_loss_and_resize() -> None:
    a = torch.randn(4, 5, 8)
    valid = torch.zeros(4, 5, dtype=torch.bool)
    valid[:2] = True
    assert float(cosine_loss(a, a * 3, valid)) == pytest.approx(0.0, abs=1e-6)
    assert float(cosine_loss(a, -a, valid)) == pytest.approx(2.0, abs=1e-5)
    z = cosine_loss(a.requires_grad_(), a.detach(), torch.zeros(4, 5, dtype=torch.bool))
    assert float(z.detach()) == 0.0 and z.requires_grad  # no valid pixel: zero, still in the graph
    f, v = resize_reference(torch.randn(3, 4, 8), torch.ones(3, 4, dtype=torch.bool), (9, 12))
    assert f.shape == (9, 12, 8) and v.all()


def test_decoder_heads_and_round_trip(tmp_path) -> None:
    dec = FeatureDecoder(8, 16, hidden=12, part=False)
    obj, part = dec(torch.randn(5, 8))
    assert obj.shape == (5, 16) and part is None
    with pytest.raises(ValueError, match="without the part branch"):
        dec.head("part")
    fr = frames(3)
    scene = initialise(fr, SplatConfig(max_gaussians=200, latent_dim=8))
    prepare_distillation(scene, fr, [0, 1], SimLabelFeatures(encoder=HashTextEncoder(16)))
    save_scene(scene, tmp_path / "s")
    back = load_scene(tmp_path / "s")
    z = torch.randn(3, 8)
    assert torch.allclose(back.decoder(z)[1], scene.decoder(z)[1])


def test_distillation_reduces_the_cosine_loss() -> None:
    fr = frames(4)
    cfg = SplatConfig(
        max_gaussians=150, latent_dim=8, iterations=25, train_max_width=16, lr_latents=0.05
    )
    scene = initialise(fr, cfg)
    src = SimLabelFeatures(encoder=HashTextEncoder(16))
    fcfg = FeatureConfig(hidden=16, lambda_feature=1.0, lambda_part=2.0)
    d = prepare_distillation(scene, fr, [0, 1, 2, 3], src, fcfg, seed=0)

    def loss_now() -> float:
        total = 0.0
        with torch.no_grad():
            for i in range(4):
                view = prepare_view(fr[i], cfg.train_max_width)
                out = render_view(scene.params(), view, cfg, with_features=True)
                total += float(d.loss(out, i))
        return total / 4

    before = loss_now()
    lat0 = scene.latents.clone()
    optimise(scene, fr, cfg, feature_loss=d.loss, seed=0)
    after = loss_now()
    assert after < 0.5 * before, (before, after)
    assert not torch.equal(scene.latents, lat0)
    # The hook is a plain function of (render, frame index).
    assert make_feature_loss(scene.decoder, d.references, fcfg) is not None


def test_build_with_sim_features_fills_report_and_labels(tmp_path) -> None:
    fr = frames(5)
    cfg = SplatConfig(max_gaussians=200, iterations=5, train_max_width=24, heldout_every=5)
    src = SimLabelFeatures(encoder=HashTextEncoder(16))
    r = build_scene(fr, cfg, features=src)
    assert r.report["seconds"]["features"] > 0
    assert r.report["features"]["name"].startswith("sim-labels (ground-truth names")
    assert r.report["features"]["cache_misses"] == 4
    gt = scene_ground_truth(r.scene)
    assert gt is not None and "mug" in gt.object_names and gt.known.mean() > 0.5
    assert r.scene.decoder is not None and r.scene.metadata["features"]["backend"] == "sim"
    # The simulator's names fill the object list (the setting, such as the table, is not
    # an object), each on the Gaussians labelled with it.
    listed = {o.words: o for o in r.scene.objects}
    assert "mug" in listed and "table" not in listed
    for name, o in listed.items():
        assert o.source == "truth" and np.array_equal(
            o.indices, np.nonzero(gt.object_mask(name))[0]
        )
