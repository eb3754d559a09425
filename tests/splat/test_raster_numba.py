"""The compiled CPU backend (numba) against the reference and the torch backend."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("numba")

from splat.raster import RasterConfig, rasterize
from tests.splat.test_raster import DT, _camera, _loss, _render, _scene


def _grads(s, bg, width, height, f, backend, **kw):
    out = _render(s, width, height, f, backend, background=bg, **kw)
    inputs = [*s.values(), bg]
    return out, torch.autograd.grad(_loss(out), inputs)


@pytest.mark.parametrize("seed", [0, 1])
def test_numba_matches_reference_values_and_gradients(seed):
    s = {k: v.requires_grad_() for k, v in _scene(80, seed).items()}
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=DT, requires_grad=True)
    ref, g_ref = _grads(s, bg, 26, 19, 28.0, "reference")
    fast, g_fast = _grads(s, bg, 26, 19, 28.0, "numba")
    assert fast.backend == "numba"
    for name in ("rgb", "depth", "features", "alpha"):
        torch.testing.assert_close(getattr(fast, name), getattr(ref, name), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fast.radii, ref.radii)
    for a, b in zip(g_fast, g_ref, strict=True):
        assert b.abs().max() > 0
        torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-8)


def test_numba_matches_torch_float32_on_a_bigger_scene():
    s = {k: v.float().requires_grad_() for k, v in _scene(3000, 2, log_scale=-3.0).items()}
    bg = torch.tensor([0.1, 0.3, 0.2], requires_grad=True)
    t, g_t = _grads(s, bg, 64, 48, 60.0, "torch")
    n, g_n = _grads(s, bg, 64, 48, 60.0, "numba")
    assert 0.3 < float(t.alpha.detach().mean()) < 0.99
    for name in ("rgb", "depth", "features", "alpha"):
        torch.testing.assert_close(getattr(n, name), getattr(t, name), rtol=1e-4, atol=1e-4)
    assert (n.radii != t.radii).any(dim=-1).float().mean() < 1e-3
    for a, b in zip(g_n, g_t, strict=True):
        assert a.dtype == b.dtype == torch.float32
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-3 * float(b.abs().max()))


def test_numba_gradcheck_float64():
    s = _scene(4, 5, spread=0.15, log_scale=-2.0, d=2)
    K, T = _camera(9, 7, 10.0)
    names = ["means", "quats", "log_scales", "opacities", "colors", "features"]
    inputs = tuple(s[k].clone().requires_grad_() for k in names)
    bg = torch.tensor([0.3, 0.1, 0.6], dtype=DT)

    def f(means, quats, log_scales, opacities, colors, features):
        out = rasterize(
            means,
            quats,
            log_scales,
            opacities,
            colors,
            K,
            T,
            9,
            7,
            features=features,
            backend="numba",
            background=bg,
        )
        return out.rgb, out.depth, out.features, out.alpha

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_numba_cutoff_clamp_and_config_match_reference():
    n = 40
    s = _scene(n, 4, spread=0.0, log_scale=-1.5)
    s["means"][:, 2] = torch.linspace(1.0, 3.0, n, dtype=DT)
    s["opacities"] = torch.full((n,), 0.995, dtype=DT)
    for backend in ("reference", "numba"):
        out = _render(s, 12, 10, 20.0, backend)
        if backend == "reference":
            ref = out
    torch.testing.assert_close(out.rgb, ref.rgb, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(out.depth, ref.depth, rtol=1e-9, atol=1e-9)
    s = _scene(40, 7, log_scale=-1.5)
    cfg = RasterConfig(max_radius_px=2.0, near=1.8, alpha_threshold=0.02, max_alpha=0.9)
    ref = _render(s, 20, 16, 25.0, "reference", config=cfg)
    fast = _render(s, 20, 16, 25.0, "numba", config=cfg)
    torch.testing.assert_close(fast.rgb, ref.rgb, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fast.radii, ref.radii)


def test_numba_camera_gradients_fall_back_to_autograd_projection():
    s = {k: v.requires_grad_() for k, v in _scene(60, 3).items()}
    K, T = _camera(20, 16, 25.0)
    grads = {}
    for backend in ("torch", "numba"):
        Tg = T.clone().requires_grad_()
        out = rasterize(
            s["means"],
            s["quats"],
            s["log_scales"],
            s["opacities"],
            s["colors"],
            K,
            Tg,
            20,
            16,
            features=s["features"],
            backend=backend,
        )
        grads[backend] = torch.autograd.grad(_loss(out), [Tg, s["means"]])
    for a, b in zip(grads["numba"], grads["torch"], strict=True):
        assert b.abs().max() > 0
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-9)


def test_numba_empty_culled_and_no_grad():
    K, T = _camera(8, 6, 10.0)
    z3 = torch.zeros(0, 3, dtype=DT, requires_grad=True)
    bg = torch.tensor([0.1, 0.2, 0.3], dtype=DT)
    out = rasterize(
        z3,
        torch.zeros(0, 4, dtype=DT),
        torch.zeros(0, 3, dtype=DT),
        torch.zeros(0, dtype=DT),
        torch.zeros(0, 3, dtype=DT),
        K,
        T,
        8,
        6,
        backend="numba",
        background=bg,
    )
    torch.testing.assert_close(out.rgb, bg.expand(6, 8, 3))
    out.rgb.sum().backward()
    s = {k: v.requires_grad_() for k, v in _scene(5, 8).items()}
    with torch.no_grad():
        s["means"][:, 2] = -3.0
    out = _render(s, 8, 6, 10.0, "numba")
    out.rgb.sum().backward()
    assert (s["means"].grad == 0).all() and (out.alpha == 0).all()
    with torch.no_grad():
        a = _render(_scene(50, 1), 16, 12, 18.0, "numba")
    b = _render(_scene(50, 1), 16, 12, 18.0, "torch")
    torch.testing.assert_close(a.rgb, b.rgb, rtol=1e-9, atol=1e-9)


def test_numba_thread_counts_agree_and_auto_picks_it():
    s = {k: v.requires_grad_() for k, v in _scene(400, 9, log_scale=-2.8).items()}
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=DT, requires_grad=True)
    before = torch.get_num_threads()
    results = []
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            results.append(_grads(s, bg, 40, 30, 40.0, "numba"))
    finally:
        torch.set_num_threads(before)
    (a, ga), (b, gb) = results
    torch.testing.assert_close(a.rgb, b.rgb, rtol=0, atol=0)
    for x, y in zip(ga, gb, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-12)
    assert _render(s, 8, 6, 10.0, "auto").backend == "numba"


def test_numba_one_step_render_matches_its_camera_gradient_path():
    # Without camera gradients the whole render is one step (render_numba); with them the
    # projection is autograd's and compositing composite_numba: both hold the same maths.
    s = {k: v.requires_grad_() for k, v in _scene(300, 11, log_scale=-2.4, d=16).items()}
    bg = torch.tensor([0.4, 0.1, 0.7], dtype=DT, requires_grad=True)
    K, T = _camera(48, 36, 30.0)  # wider than the scene: some pixels stay empty
    results = []
    for camera_grad in (False, True):
        Tc = T.clone().requires_grad_(camera_grad)
        out = rasterize(
            *(s[k] for k in ("means", "quats", "log_scales", "opacities", "colors")),
            K,
            Tc,
            48,
            36,
            features=s["features"],
            backend="numba",
            background=bg,
        )
        results.append((out, torch.autograd.grad(_loss(out), [*s.values(), bg])))
    (a, ga), (b, gb) = results
    alpha = a.alpha.detach()
    assert 0.2 < float(alpha.mean()) < 0.99 and (alpha == 0).any()
    for name in ("rgb", "depth", "features", "alpha"):
        torch.testing.assert_close(getattr(a, name), getattr(b, name), rtol=1e-10, atol=1e-10)
    for x, y in zip(ga, gb, strict=True):
        assert y.abs().max() > 0
        torch.testing.assert_close(x, y, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("used", ["rgb", "depth", "features", "alpha"])
def test_numba_gradients_of_one_output_match_reference(used):
    # The outputs a loss leaves out reach the backward as None.
    s = {k: v.requires_grad_() for k, v in _scene(60, 12).items()}
    grads = {}
    for backend in ("reference", "numba"):
        out = _render(s, 18, 14, 20.0, backend)
        grads[backend] = torch.autograd.grad(
            (getattr(out, used) ** 2).sum(), list(s.values()), allow_unused=True
        )
    for a, b in zip(grads["numba"], grads["reference"], strict=True):
        if b is None or not b.abs().max() > 0:  # e.g. features under an rgb loss
            assert a is None or not a.abs().max() > 0
            continue
        torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_front_to_back_is_a_stable_depth_sort_of_the_visible(dtype):
    from splat.raster.numba_backend import _front_to_back

    rng = np.random.default_rng(3)
    depth = rng.choice(np.array([1.0, 1.5, 1.5000001, 2.0], dtype=dtype), 500)  # many ties
    rad = rng.integers(0, 3, (500, 2)).astype(np.int32)
    visible = np.flatnonzero(rad[:, 0] > 0)
    expected = visible[np.argsort(depth[visible], kind="stable")]
    np.testing.assert_array_equal(_front_to_back(depth, rad), expected)
    assert _front_to_back(depth, np.zeros_like(rad)).shape == (0,)
