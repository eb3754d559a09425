"""Grasps on a (small, synthetic) Gaussian scene: rendered surface, views, results."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from grasp.scene_grasps import (
    SCENE_GRASP_CONFIG,
    SurfaceConfig,
    estimate_table_plane,
    pick_views,
    propose_on_scene,
    surface_cloud,
)
from grasp.synthetic import HANDLE, TABLE, synthetic_mug
from tests.grasp.flat_mug import CAMS, flat_mug_scene


@pytest.fixture(scope="module")
def mug():
    pytest.importorskip("torch")
    return flat_mug_scene()


def _surface(scene, g, config=SurfaceConfig()):
    from grasp.scene_grasps import _np

    part = np.flatnonzero(g.labels == HANDLE)
    return surface_cloud(
        _np(scene.means),
        _np(scene.quats),
        _np(scene.log_scales),
        _np(scene.opacities),
        part,
        None,
        CAMS,
        np.array([0.0, 0.0, 1.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        config,
    )


def test_rendered_surface_lies_on_the_object_with_its_normals(mug):
    from scipy.spatial import cKDTree

    scene, g, truth = mug
    sc = _surface(scene, g)
    r = sc.rendered
    assert r.sum() > 500
    d, j = cKDTree(truth.points).query(sc.points[r])
    # Measured 1.9 mm (expected depth sits ~1.5 mm outside curved surfaces, tangent
    # splats); a wrong pixel or camera convention puts it centimetres off.
    assert np.median(d) < 0.003, np.median(d)
    cos = np.abs(np.einsum("ij,ij->i", sc.normals[r], truth.normals[j]))
    assert np.median(cos) > np.cos(np.deg2rad(15.0))
    # The part label comes from the part's Gaussians: rendered part points are the handle.
    assert sc.is_part[r].sum() > 50
    assert np.mean(truth.labels[j[sc.is_part[r]]] == HANDLE) > 0.9
    # Normals face the cameras that saw them: outwards, as the truth's.
    outward = np.einsum("ij,ij->i", sc.normals[r], truth.normals[j])
    assert np.mean(outward > 0) > 0.9


@pytest.fixture(scope="module")
def handle_grasps(mug):
    """The handle's grasps on the fixture, seen by its cameras, on its z = 0 table."""
    scene, g, _ = mug
    part = np.flatnonzero(g.labels == HANDLE)
    return propose_on_scene(
        scene, part, camera_positions=CAMS, table_plane=np.array([0.0, 0.0, 1.0, 0.0])
    )


def test_top_grasps_come_from_the_rendered_part(handle_grasps):
    # That they close on the handle's true geometry: tests/app/test_sim_check.py.
    res = handle_grasps
    assert res.grasps, res.reason
    assert res.counts["surface_part_points"] > 0
    for k in ("surface_render", "collision", "total"):
        assert k in res.timings


def test_without_cameras_or_table_it_synthesises_views_and_finds_the_plane(mug, monkeypatch):
    import grasp.scene_grasps as scene_grasps

    propose, given = scene_grasps.propose_grasps, {}

    def spy(*args, **kwargs):
        given["table_plane"] = kwargs["table_plane"]
        return propose(*args, **kwargs)

    monkeypatch.setattr(scene_grasps, "propose_grasps", spy)
    scene, g, _ = mug
    part = np.flatnonzero(g.labels == HANDLE)
    res = propose_on_scene(scene, part)
    assert res.grasps, res.reason
    # The sampler got the fixture's table, z = 0 exactly (synthetic_mug adds no noise). The
    # plane fit refits on every centre within its 1 cm band, the mug wall's lowest 5 mm
    # too, which tilts and lifts it a little (measured 0.13°, 1.1 mm); a wrong plane (the
    # mug's rim, a wall) is centimetres or tens of degrees off.
    plane = given["table_plane"]
    assert plane is not None
    assert np.degrees(np.arccos(plane[2])) < 1.0 and abs(plane[3]) < 0.002, plane


def test_empty_and_bad_selections(mug):
    scene = mug[0]
    res = propose_on_scene(scene, np.zeros(0, dtype=np.int64))
    assert not res.grasps and "empty" in res.reason
    with pytest.raises(ValueError, match="part_indices"):
        propose_on_scene(scene, np.array([len(scene) + 5]))
    with pytest.raises(ValueError, match="part_indices"):
        propose_on_scene(scene, np.array([0.5, 1.5]))
    with pytest.raises(ValueError, match="table_plane"):
        propose_on_scene(scene, np.array([0, 1]), table_plane=np.array([0.0, 0.0, np.nan, 0.0]))


def test_a_faint_part_renders_nothing_and_says_so(mug):
    scene, g, _ = mug
    faint = scene.clone()
    part = np.flatnonzero(g.labels == HANDLE)
    faint.opacity_logits[part] = -12.0  # invisible
    res = propose_on_scene(faint, part, camera_positions=CAMS)
    assert not res.grasps
    assert "render" in res.reason or "part" in res.reason


def test_pick_views_spreads_directions_and_starts_top_down():
    centre = np.zeros(3)
    cams = np.array([[0.3, 0, 0.3], [0.31, 0.01, 0.3], [0, 0.3, 0.3], [0, 0, 0.5], [-0.3, 0, 0.3]])
    up = np.array([0.0, 0.0, 1.0])
    v = pick_views(centre, cams, up, SurfaceConfig(views=3))
    assert len(v) == 3
    np.testing.assert_allclose(v[0], [0, 0, 0.5])
    # The near-duplicate of a chosen camera is not picked while far ones are left.
    assert not (any(np.allclose(x, cams[0]) for x in v) and any(np.allclose(x, cams[1]) for x in v))
    synth = pick_views(centre, None, up, SurfaceConfig(views=4))
    assert len(synth) == 4 and np.all(synth[:, 2] > 0)


def test_table_plane_is_found_facing_up(mug):
    _, g, _ = mug
    plane = estimate_table_plane(g.points, np.array([0.0, 0.0, 1.0]))
    assert plane is not None
    assert plane[2] > 0.99 and abs(plane[3]) < 0.002
    assert estimate_table_plane(g.points[g.labels != TABLE][:40], np.array([0.0, 0.0, 1.0])) is None


def test_purity_filter_drops_hands_holding_mostly_other_points():
    from grasp.sampler import propose_grasps

    sc = synthetic_mug(5000, seed=0)
    part = sc.labels == HANDLE
    cams = np.array([[0.4, 0.0, 0.4], [-0.3, 0.3, 0.4], [0.0, -0.4, 0.5]])
    base = replace(SCENE_GRASP_CONFIG, friction_deg=20.0, min_part_fraction=0.0)
    loose = propose_grasps(sc.points, part, normals=sc.normals, camera_positions=cams, config=base)
    strict = propose_grasps(
        sc.points,
        part,
        normals=sc.normals,
        camera_positions=cams,
        config=replace(base, min_part_fraction=1.0),
    )
    assert strict.counts["enough_points"] <= loose.counts["enough_points"]
    assert all(g.n_part_points > 0 for g in strict.grasps)


def test_a_cropped_view_renders_the_pixels_of_the_square_one(mug):
    import torch

    from grasp.scene_grasps import _crop_to_box, _np, _view
    from splat.raster import rasterize

    scene, g, _ = mug
    part = _np(scene.means)[g.labels == HANDLE]
    lo, hi = part.min(0) - 0.02, part.max(0) + 0.02
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo)) / 2
    T, K = _view(centre + np.array([0.0, 0.0, 0.45]), centre, radius, np.array([0, 0, 1.0]), 96)
    Kc, w, h = _crop_to_box(T, K, 96, lo, hi, 3)
    assert w * h < 0.8 * 96 * 96  # the box fills less than the square holding its sphere
    u0, v0 = round(K[0, 2] - Kc[0, 2]), round(K[1, 2] - Kc[1, 2])

    def render(KK, ww, hh):
        f32 = dict(dtype=torch.float32)
        return rasterize(
            scene.means, scene.quats, scene.log_scales, scene.opacities,
            torch.zeros(len(scene), 3), torch.as_tensor(KK, **f32),
            torch.as_tensor(np.linalg.inv(T), **f32), ww, hh,
        )  # fmt: skip

    full, crop = render(K, 96, 96), render(Kc, w, h)
    np.testing.assert_allclose(
        crop.depth.numpy(), full.depth.numpy()[v0 : v0 + h, u0 : u0 + w], atol=1e-4
    )
    # Every point of the box that the square view sees lies inside the crop.
    v, u = np.nonzero(full.alpha.numpy() > 0.5)
    d = full.depth.numpy()[v, u]
    p_cam = np.stack([(u + 0.5 - K[0, 2]) * d / K[0, 0], (v + 0.5 - K[1, 2]) * d / K[1, 1], d], 1)
    p = p_cam @ T[:3, :3].T + T[:3, 3]
    inside = np.all((p >= lo) & (p <= hi), axis=1)
    assert inside.any()
    assert np.all(
        (u[inside] >= u0) & (u[inside] < u0 + w) & (v[inside] >= v0) & (v[inside] < v0 + h)
    )


def test_unrendered_opaque_gaussians_fill_the_holes_of_the_surface(mug):
    import torch

    from splat.scene import GaussianScene

    scene, g, _ = mug
    part = np.flatnonzero(g.labels == HANDLE)
    top = scene.means[torch.as_tensor(part)].max(0).values
    lone = top + torch.tensor([0.0, 0.0, 0.02])  # 2 cm over the handle, in free space
    more = GaussianScene(
        torch.cat([scene.means, lone[None]]),
        quats=torch.cat([scene.quats, torch.tensor([[1.0, 0, 0, 0]])]),
        log_scales=torch.cat([scene.log_scales, torch.full((1, 3), np.log(0.002))]),
        opacity_logits=torch.cat([scene.opacity_logits, torch.tensor([-0.85])]),  # α 0.3
    )

    def has_lone(config):
        sc = _surface(more, g, config)
        return bool(np.any(np.all(np.abs(sc.points - lone.numpy()) < 1e-6, axis=1)))

    # Too faint to render a surface pixel (min_alpha 0.7), opaque enough to collide with.
    assert has_lone(SurfaceConfig())
    assert not has_lone(SurfaceConfig(hole_fill_m=0.0))


def test_the_table_plane_takes_the_light_the_gaussians_leave():
    from grasp.scene_grasps import _over_table, _view

    up = np.array([0.0, 0.0, 1.0])
    T, K = _view(np.array([0.0, 0.0, 0.45]), np.zeros(3), 0.05, up, 16)
    alpha = np.zeros((16, 16))
    alpha[8, 8] = 0.5
    depth = np.zeros((16, 16))
    depth[8, 8] = 0.30
    a, d = _over_table(alpha, depth, K, T, np.array([0.0, 0.0, 1.0, 0.0]))
    assert np.allclose(a, 1.0)
    # Looking straight down, the plane is at camera depth 0.45 m in every pixel.
    assert d[8, 8] == pytest.approx(0.5 * 0.30 + 0.5 * 0.45)
    assert d[0, 0] == pytest.approx(0.45)
    # A plane behind the camera takes nothing.
    a2, d2 = _over_table(alpha, depth, K, T, np.array([0.0, 0.0, 1.0, -1.0]))
    assert np.array_equal(a2, alpha) and d2[8, 8] == pytest.approx(0.30)


def test_on_a_gaussian_scene_the_pad_sweep_clearance_is_a_term_of_the_score(handle_grasps):
    from grasp.types import SCORE_TERMS

    res = handle_grasps
    assert res.grasps, res.reason
    for gr in res.grasps:  # the card's terms and weights give the score it was ranked by
        assert tuple(gr.terms) == (*SCORE_TERMS, "clearance")
        w = sum(gr.weights.values())
        total = sum(gr.weights[k] * gr.terms[k] for k in gr.terms) / w
        assert total == pytest.approx(gr.score, abs=1e-9)
    scores = [gr.score for gr in res.grasps]
    assert scores == sorted(scores, reverse=True)
