"""The tile-free torch rasteriser against the brute-force reference, plus analytic cases."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

from splat.raster import (
    RasterConfig,
    covariance_from_quat_scale,
    invert_se3,
    quat_to_rotmat,
    rasterize,
)

DT = torch.float64


def _camera(width: int, height: int, f: float, dtype=DT):
    K = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]], dtype=dtype)
    return K, torch.eye(4, dtype=dtype)


def _scene(n: int, seed: int, dtype=DT, spread=0.35, log_scale=-2.6, d=5):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g, dtype=dtype) * spread
    means[:, 2] += 2.0
    return {
        "means": means,
        "quats": torch.randn(n, 4, generator=g, dtype=dtype),
        "log_scales": torch.randn(n, 3, generator=g, dtype=dtype) * 0.3 + log_scale,
        "opacities": torch.rand(n, generator=g, dtype=dtype) * 0.85 + 0.1,
        "colors": torch.rand(n, 3, generator=g, dtype=dtype),
        "features": torch.randn(n, d, generator=g, dtype=dtype),
    }


def _render(s, width, height, f, backend, **kw):
    K, T = _camera(width, height, f, s["means"].dtype)
    return rasterize(
        s["means"],
        s["quats"],
        s["log_scales"],
        s["opacities"],
        s["colors"],
        K,
        T,
        width,
        height,
        features=s.get("features"),
        backend=backend,
        **kw,
    )


def _loss(out, seed=7):
    g = torch.Generator().manual_seed(seed)
    total = 0.0
    for name in ("rgb", "depth", "features", "alpha"):
        t = getattr(out, name)
        total = total + (t * torch.randn(t.shape, generator=g, dtype=t.dtype)).sum()
    return total


@pytest.mark.parametrize("seed", [0, 1])
def test_torch_matches_reference_values_and_gradients(seed):
    s = {k: v.requires_grad_() for k, v in _scene(80, seed).items()}
    bg = torch.tensor([0.2, 0.5, 0.9], dtype=DT, requires_grad=True)
    inputs = [*s.values(), bg]
    results = {}
    for backend in ("reference", "torch"):
        out = _render(s, 26, 19, 28.0, backend, background=bg)
        assert out.backend == backend
        results[backend] = (out, torch.autograd.grad(_loss(out), inputs))
    ref, fast = results["reference"][0], results["torch"][0]
    assert 0.1 < float(ref.alpha.detach().mean()) < 0.95  # a scene that actually overlaps
    for name in ("rgb", "depth", "features", "alpha"):
        torch.testing.assert_close(getattr(fast, name), getattr(ref, name), rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fast.radii, ref.radii)
    for g_ref, g_fast in zip(results["reference"][1], results["torch"][1], strict=True):
        assert g_ref.abs().max() > 0
        torch.testing.assert_close(g_fast, g_ref, rtol=1e-7, atol=1e-8)


def test_float32_agrees_with_reference_to_1e5():
    s = {k: v.float() for k, v in _scene(150, 3).items()}
    ref = _render(s, 32, 24, 34.0, "reference")
    fast = _render(s, 32, 24, 34.0, "torch")
    for name in ("rgb", "depth", "features", "alpha"):
        torch.testing.assert_close(getattr(fast, name), getattr(ref, name), rtol=1e-5, atol=1e-5)


def test_opaque_stack_hits_transmittance_cutoff_like_reference():
    # 40 near-opaque Gaussians on the optical axis: T falls below 1e-4 after two of them,
    # so the stop rule (not the alpha clamp) decides what the centre pixel sees.
    n = 40
    s = _scene(n, 4, spread=0.0, log_scale=-1.5)
    s["means"][:, 2] = torch.linspace(1.0, 3.0, n, dtype=DT)
    s["opacities"] = torch.full((n,), 0.995, dtype=DT)
    ref = _render(s, 12, 10, 20.0, "reference")
    fast = _render(s, 12, 10, 20.0, "torch")
    torch.testing.assert_close(fast.rgb, ref.rgb, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(fast.depth, ref.depth, rtol=1e-9, atol=1e-9)
    centre = fast.alpha[5, 6]
    assert 1 - 1e-3 < centre < 1 - RasterConfig().transmittance_cutoff
    # Alpha clamps at 0.999, so the front two (T = 1e-6 after them) would pass the cut-off.
    assert fast.depth[5, 6] < 1.1


def test_gradcheck_float64_torch_backend():
    s = _scene(4, 5, spread=0.15, log_scale=-2.0, d=2)
    K, T = _camera(9, 7, 10.0)
    names = ["means", "quats", "log_scales", "opacities", "colors", "features"]
    inputs = tuple(s[k].clone().requires_grad_() for k in names)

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
            backend="torch",
            background=torch.tensor([0.3, 0.1, 0.6], dtype=DT),
        )
        return out.rgb, out.depth, out.features, out.alpha

    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5, rtol=1e-4)


def test_single_gaussian_peak_is_its_opacity_colour_and_depth():
    # Mean projects to (5.5, 3.5): the centre of pixel (x=5, y=3).
    W, H, f, z = 11, 7, 20.0, 2.0
    K, T = _camera(W, H, f)
    means = torch.tensor([[0.0, 0.0, z]], dtype=DT)
    colors = torch.tensor([[0.9, 0.2, 0.1]], dtype=DT)
    bg = torch.tensor([0.0, 1.0, 0.0], dtype=DT)
    o = 0.6
    out = rasterize(
        means,
        torch.tensor([[1.0, 0, 0, 0]], dtype=DT),
        torch.full((1, 3), -2.5, dtype=DT),
        torch.tensor([o], dtype=DT),
        colors,
        K,
        T,
        W,
        H,
        backend="torch",
        background=bg,
    )
    assert out.alpha.argmax() == 3 * W + 5
    assert out.alpha[3, 5].item() == pytest.approx(o, rel=1e-12)
    torch.testing.assert_close(out.rgb[3, 5], colors[0] * o + bg * (1 - o))
    assert out.depth[3, 5].item() == pytest.approx(z, rel=1e-12)
    # Symmetric footprint about the centre pixel; background where nothing lands.
    torch.testing.assert_close(out.alpha[3, 4], out.alpha[3, 6])
    torch.testing.assert_close(out.rgb[0, 0], bg)
    assert out.depth[0, 0] == 0


def test_front_gaussian_occludes_and_input_order_does_not_matter():
    W, H = 9, 9
    K, T = _camera(W, H, 15.0)
    means = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 1.5]], dtype=DT)
    quats = torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0]], dtype=DT)
    log_scales = torch.log(torch.tensor([[0.3, 0.3, 0.3], [0.1, 0.1, 0.1]], dtype=DT))
    opac = torch.tensor([0.9, 0.8], dtype=DT)
    colors = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=DT)
    a = rasterize(means, quats, log_scales, opac, colors, K, T, W, H, backend="torch")
    perm = torch.tensor([1, 0])
    b = rasterize(
        means[perm],
        quats[perm],
        log_scales[perm],
        opac[perm],
        colors[perm],
        K,
        T,
        W,
        H,
        backend="torch",
    )
    torch.testing.assert_close(a.rgb, b.rgb)
    blue_first = 0.8 * 1.0
    assert a.rgb[4, 4, 2].item() == pytest.approx(blue_first, rel=1e-6)
    assert a.rgb[4, 4, 0] < 0.2 * 0.9 + 1e-9
    assert 1.5 < a.depth[4, 4] < 1.5 + 0.2 * 1.5 + 1e-9


def test_gaussians_behind_camera_or_beyond_far_are_culled():
    s = _scene(30, 6)
    s["means"][:10, 2] = -1.0
    s["means"][10:20, 2] = 500.0
    out = _render(s, 16, 12, 18.0, "torch")
    assert (out.radii[:20] == 0).all()
    keep = {k: v[20:] for k, v in s.items()}
    only_front = _render(keep, 16, 12, 18.0, "torch")
    torch.testing.assert_close(out.rgb, only_front.rgb)
    near = _render(s, 16, 12, 18.0, "torch", near=2.0)
    assert (near.radii[s["means"][:, 2] < 2.0] == 0).all()


def test_max_radius_clamp_matches_reference():
    s = _scene(40, 7, log_scale=-1.5)
    cfg = RasterConfig(max_radius_px=2.0)
    ref = _render(s, 20, 16, 25.0, "reference", config=cfg)
    fast = _render(s, 20, 16, 25.0, "torch", config=cfg)
    full = _render(s, 20, 16, 25.0, "torch")
    torch.testing.assert_close(fast.rgb, ref.rgb, rtol=1e-9, atol=1e-9)
    assert int(fast.radii.max()) <= 2 < int(full.radii.max())


def test_empty_scene_renders_background_and_backward_runs():
    K, T = _camera(8, 6, 10.0)
    z3 = torch.zeros(0, 3, dtype=DT, requires_grad=True)
    bg = torch.tensor([0.1, 0.2, 0.3], dtype=DT)
    for backend in ("torch", "reference"):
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
            features=torch.zeros(0, 4, dtype=DT),
            backend=backend,
            background=bg,
        )
        assert out.rgb.shape == (6, 8, 3) and out.features.shape == (6, 8, 4)
        torch.testing.assert_close(out.rgb, bg.expand(6, 8, 3))
        assert (out.alpha == 0).all() and (out.depth == 0).all()
        out.rgb.sum().backward()


def test_all_culled_scene_still_has_zero_gradients():
    s = {k: v.requires_grad_() for k, v in _scene(5, 8).items()}
    with torch.no_grad():
        s["means"][:, 2] = -3.0
    out = _render(s, 8, 6, 10.0, "torch")
    out.rgb.sum().backward()
    assert (s["means"].grad == 0).all() and (out.alpha == 0).all()


def _args(n=3):
    s = _scene(n, 9)
    K, T = _camera(8, 6, 10.0)
    return [s["means"], s["quats"], s["log_scales"], s["opacities"], s["colors"], K, T, 8, 6]


@pytest.mark.parametrize(
    ("index", "bad", "name"),
    [
        (0, torch.zeros(3, 2, dtype=DT), "means"),
        (1, torch.zeros(2, 4, dtype=DT), "quats"),
        (2, torch.zeros(3, 4, dtype=DT), "log_scales"),
        (3, torch.zeros(3, 1, dtype=DT), "opacities"),
        (4, torch.zeros(3, 4, dtype=DT), "colors"),
        (5, torch.eye(3, dtype=DT)[:2], "K"),
        (6, torch.eye(3, dtype=DT), "T_cam_world"),
        (7, 0, "width"),
        (8, -4, "height"),
        (3, torch.full((3,), 1.5, dtype=DT), "opacities"),
        (3, torch.full((3,), 0.5, dtype=torch.float32), "opacities"),
    ],
)
def test_bad_input_raises_value_error_naming_argument(index, bad, name):
    args = _args()
    args[index] = bad
    with pytest.raises(ValueError, match=name):
        rasterize(*args)


@pytest.mark.parametrize("name", ["means", "log_scales", "colors", "K"])
def test_non_finite_input_is_rejected(name):
    args = _args()
    index = {"means": 0, "log_scales": 2, "colors": 4, "K": 5}[name]
    args[index] = args[index].clone()
    args[index].view(-1)[0] = math.nan if name != "K" else math.inf
    with pytest.raises(ValueError, match=f"{name} contains non-finite"):
        rasterize(*args)


def test_bad_features_background_and_backend():
    args = _args()
    with pytest.raises(ValueError, match="features"):
        rasterize(*args, features=torch.zeros(2, 5, dtype=DT))
    with pytest.raises(ValueError, match="background"):
        rasterize(*args, background=torch.zeros(4, dtype=DT))
    with pytest.raises(ValueError, match="backend"):
        rasterize(*args, backend="opengl")


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the no-CUDA path")
def test_gsplat_without_cuda_is_a_clear_error_and_auto_falls_back():
    with pytest.raises(ValueError, match=r"gsplat.*CUDA"):
        rasterize(*_args(), backend="gsplat")
    try:
        import numba  # noqa: F401

        expected = "numba"
    except ImportError:
        expected = "torch"
    assert rasterize(*_args(), backend="auto").backend == expected


def test_reference_refuses_big_images():
    s = _scene(2000, 10)
    with pytest.raises(ValueError, match="brute force"):
        _render(s, 64, 48, 50.0, "reference")


def test_covariance_from_quat_scale_and_helpers():
    g = torch.Generator().manual_seed(11)
    q = torch.randn(6, 4, generator=g, dtype=DT)
    ls = torch.randn(6, 3, generator=g, dtype=DT)
    cov = covariance_from_quat_scale(q, ls)
    torch.testing.assert_close(cov, cov.transpose(-1, -2))
    eig = torch.linalg.eigvalsh(cov)
    torch.testing.assert_close(eig.sort(-1).values, torch.exp(2 * ls).sort(-1).values)
    torch.testing.assert_close(covariance_from_quat_scale(3.0 * q, ls), cov)
    # 90 degrees about z swaps the x and y variances.
    qz = torch.tensor([[math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]], dtype=DT)
    c = covariance_from_quat_scale(qz, torch.log(torch.tensor([[1.0, 2.0, 3.0]], dtype=DT)))
    torch.testing.assert_close(torch.diagonal(c[0]), torch.tensor([4.0, 1.0, 9.0], dtype=DT))
    R = quat_to_rotmat(q)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=DT).expand(6, 3, 3))
    Tm = torch.eye(4, dtype=DT)
    Tm[:3, :3] = R[0]
    Tm[:3, 3] = torch.tensor([0.3, -1.0, 2.0], dtype=DT)
    torch.testing.assert_close(invert_se3(Tm) @ Tm, torch.eye(4, dtype=DT))


def test_numpy_camera_is_accepted():
    s = _scene(20, 14)
    K, T = _camera(10, 8, 12.0)
    a = _render(s, 10, 8, 12.0, "torch")
    b = rasterize(
        s["means"],
        s["quats"],
        s["log_scales"],
        s["opacities"],
        s["colors"],
        K.numpy(),
        T.numpy(),
        10,
        8,
        features=s["features"],
        backend="torch",
    )
    torch.testing.assert_close(a.rgb, b.rgb)


def test_camera_pose_moves_the_image():
    s = _scene(60, 12)
    K, _ = _camera(20, 16, 25.0)
    T_world_cam = torch.eye(4, dtype=DT)
    T_world_cam[0, 3] = 0.05  # camera 5 cm to the right: the image shifts left
    moved = rasterize(
        s["means"] + torch.tensor([0.05, 0, 0], dtype=DT),
        s["quats"],
        s["log_scales"],
        s["opacities"],
        s["colors"],
        K,
        invert_se3(T_world_cam),
        20,
        16,
        backend="torch",
    )
    base = _render(s, 20, 16, 25.0, "torch")
    torch.testing.assert_close(moved.rgb, base.rgb)


def test_config_is_frozen_and_validated():
    cfg = RasterConfig()
    assert (cfg.tile_size, cfg.eps2d, cfg.alpha_threshold) == (16, 0.3, 1 / 255)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.eps2d = 0.1  # type: ignore[misc]
    for bad in (
        {"tile_size": 0},
        {"near": 2.0, "far": 1.0},
        {"max_alpha": 1.0},
        {"transmittance_cutoff": 1.0},
        {"max_radius_px": 0.0},
        {"eps2d": -1.0},
    ):
        with pytest.raises(ValueError, match="RasterConfig"):
            RasterConfig(**bad)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_gsplat_matches_torch_on_cuda():
    pytest.importorskip("gsplat")
    s = {k: v.float().cuda().requires_grad_() for k, v in _scene(400, 13).items()}
    bg = torch.tensor([0.2, 0.4, 0.6], device="cuda")
    outs, grads = {}, {}
    for backend in ("torch", "gsplat"):
        out = _render(s, 64, 48, 60.0, backend, background=bg)
        outs[backend] = out
        grads[backend] = torch.autograd.grad(_loss(out), list(s.values()))
    for name in ("rgb", "depth", "features", "alpha"):
        torch.testing.assert_close(
            getattr(outs["gsplat"], name), getattr(outs["torch"], name), rtol=1e-3, atol=1e-3
        )
    torch.testing.assert_close(outs["gsplat"].radii, outs["torch"].radii)
    for g_t, g_g in zip(grads["torch"], grads["gsplat"], strict=True):
        torch.testing.assert_close(g_g, g_t, rtol=1e-2, atol=1e-3)


def test_warm_up_renders_its_gaussians_with_the_asked_channels():
    from splat.raster import warm_up

    out = warm_up(features=3)
    assert out.features.shape == (8, 8, 3)
    assert float(out.alpha.max()) > 0.5 and float(out.alpha[0, 0]) < 0.05  # drawn, centred
