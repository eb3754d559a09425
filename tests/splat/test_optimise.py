"""Optimisation on a tiny synthetic plane scene: loss goes down, seeds, masks, hooks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from splat.config import SplatConfig
from splat.init import initialise
from splat.optimise import optimise, prepare_view, train_size
from tests.splat.test_init import plane_frames

CFG = SplatConfig(max_gaussians=250, init_stride=2, iterations=25, train_max_width=32, latent_dim=4)


@pytest.fixture(scope="module")
def frames():
    return plane_frames(n=4, width=48, height=36)


def _grey_scene(frames):
    s = initialise(frames, CFG)
    s.colors = torch.full((len(s), 3), 0.5)  # wrong colours: something to learn
    return s


def test_loss_goes_down(frames) -> None:
    s = _grey_scene(frames)
    r = optimise(s, frames, CFG, seed=0)
    assert len(r.losses) == CFG.iterations
    assert np.mean(r.losses[-5:]) < 0.8 * np.mean(r.losses[:5])
    assert not s.means.requires_grad


def test_deterministic_with_seed(frames) -> None:
    a, b = _grey_scene(frames), _grey_scene(frames)
    cfg = SplatConfig(**{**CFG.__dict__, "iterations": 10})
    optimise(a, frames, cfg, seed=3)
    optimise(b, frames, cfg, seed=3)
    for k, v in a.params().items():
        assert torch.equal(v, getattr(b, k)), k


def test_mask_freezes_other_gaussians_bit_exactly(frames) -> None:
    s = _grey_scene(frames)
    before = s.clone()
    mask = torch.zeros(len(s), dtype=torch.bool)
    mask[::2] = True
    calls = []
    optimise(s, frames, CFG, mask=mask, seed=0, progress=lambda *a: calls.append(a))
    for k, v in s.params().items():
        assert torch.equal(v[~mask], getattr(before, k)[~mask]), k
    assert not torch.equal(s.sh_dc[mask], before.sh_dc[mask])
    assert calls[-1] == ("optimise", CFG.iterations, CFG.iterations)


def test_empty_pixel_mask_changes_nothing(frames) -> None:
    s = _grey_scene(frames)
    before = s.clone()
    masks = [np.zeros(f.depth.shape, bool) for f in frames]
    optimise(s, frames, SplatConfig(**{**CFG.__dict__, "iterations": 5}), pixel_masks=masks)
    for k, v in s.params().items():
        assert torch.equal(v, getattr(before, k)), k


def test_feature_loss_hook_trains_latents_and_decoder(frames) -> None:
    s = _grey_scene(frames)
    dec = torch.nn.Linear(4, 2)
    s.set_decoder(dec, in_features=4, out_features=2)
    w0 = dec.weight.detach().clone()
    seen = []

    def feature_loss(render, frame_index):
        seen.append((tuple(render.features.shape), frame_index))
        return (s.decoder(render.features) - 1.0).abs().mean()

    optimise(s, frames, SplatConfig(**{**CFG.__dict__, "iterations": 5}), feature_loss=feature_loss)
    w, h = train_size(48, 36, 32)
    assert seen and all(shape == (h, w, 4) for shape, _ in seen)
    assert s.latents.abs().sum() > 0 and not torch.equal(dec.weight, w0)


def test_densify_and_prune_change_count(frames) -> None:
    s = _grey_scene(frames)
    s.opacity_logits[:20] = -10.0  # transparent: pruned
    cfg = SplatConfig(
        **{**CFG.__dict__, "densify": True, "densify_from": 5, "densify_every": 5,
           "densify_until": 10, "densify_grad_threshold": 0.0, "iterations": 12}
    )  # fmt: skip
    n0 = len(s)
    r = optimise(s, frames, cfg)
    assert r.gaussians == len(s) != n0
    assert torch.isfinite(s.means).all()


def test_prepare_view_downscales_k_and_depth(frames) -> None:
    f = frames[0]
    v = prepare_view(f, 24)
    assert (v.width, v.height) == (24, 18)
    assert v.K[0, 0] == pytest.approx(f.K[0, 0] / 2)
    assert v.K[0, 2] == pytest.approx((f.K[0, 2] + 0.5) / 2 - 0.5)
    assert float(v.depth.min()) > 0
    assert v.rgb.shape == (18, 24, 3) and float(v.rgb.max()) <= 1.0


def test_bad_arguments(frames) -> None:
    s = _grey_scene(frames)
    with pytest.raises(ValueError, match="no training frames"):
        optimise(s, frames, CFG, train_indices=[])
    with pytest.raises(ValueError, match="mask must be bool"):
        optimise(s, frames, CFG, mask=torch.ones(3, dtype=torch.bool))
