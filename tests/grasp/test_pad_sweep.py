"""The pads' sweep counted in Gaussians: the vectorised count against its loop twin, what
it counts, and the scene grasps it ranks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from grasp.gripper import FRANKA_HAND
from grasp.pad_sweep import pad_sweep_mass, pad_sweep_mass_loop
from tests.grasp.test_scene_grasps import mug  # noqa: F401  (the module's fixture)


def _hands(n: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.uniform(-0.02, 0.02, (n, 3))
    # Contacts 10 mm to the left, 12 mm to the right of the centre.
    local = np.array([[0.0, 0.01, 0.0], [0.0, -0.012, 0.0]])
    contacts = T[:, None, :3, 3] + np.einsum("gij,kj->gki", T[:, :3, :3], local)
    return T, contacts


def test_vectorised_count_matches_the_loop():
    rng = np.random.default_rng(0)
    T, contacts = _hands(9)
    means = rng.uniform(-0.07, 0.07, (600, 3))
    sigma = rng.uniform(0.001, 0.012, 600)
    opacity = rng.uniform(0.0, 1.0, 600)
    for sigmas in (0.5, 1.0, 2.0):
        fast = pad_sweep_mass(T, contacts, means, sigma, opacity, sigmas=sigmas)
        slow = pad_sweep_mass_loop(T, contacts, means, sigma, opacity, sigmas=sigmas)
        np.testing.assert_allclose(fast, slow, atol=1e-12)
        assert fast.sum() > 1.0  # the random cloud does reach the pads
    empty = pad_sweep_mass(T, contacts, np.zeros((0, 3)), np.zeros(0), np.zeros(0))
    np.testing.assert_array_equal(empty, np.zeros((9, 2)))


def test_what_a_pad_sweeps_through():
    """One hand at the origin, contacts at y = ±10 mm: a Gaussian counts for the pad whose
    sweep (full opening in to the contact) it reaches within one σ, and only then."""
    T = np.eye(4)[None]
    contacts = np.array([[[0.0, 0.01, 0.0], [0.0, -0.01, 0.0]]])
    g = FRANKA_HAND
    x_edge = g.pad_width_m / 2
    z_mid = g.tcp_to_tip_m - g.pad_height_m / 2
    sigma = 0.004

    def mass(p):
        return pad_sweep_mass(T, contacts, np.array([p]), np.array([sigma]), np.ones(1))[0]

    # In the left pad's sweep, between the opening and the contact.
    np.testing.assert_array_equal(mass([0.0, 0.025, z_mid]), [1.0, 0.0])
    # Beside the pad's slice by half a σ: counts; by two σ: does not.
    np.testing.assert_array_equal(mass([x_edge + 0.5 * sigma, -0.025, z_mid]), [0.0, 1.0])
    np.testing.assert_array_equal(mass([x_edge + 2 * sigma, -0.025, z_mid]), [0.0, 0.0])
    # Between the contacts (what is held, not swept) and beyond the full opening: neither.
    np.testing.assert_array_equal(mass([0.0, 0.0, z_mid]), [0.0, 0.0])
    np.testing.assert_array_equal(mass([0.0, 0.04 + 2 * sigma, z_mid]), [0.0, 0.0])


def test_scene_grasps_are_ranked_with_the_pads_sweep(mug):  # noqa: F811
    """The term only re-scores the sampler's hands: each score becomes the weighted mean of
    the sampler's and the sweep's, best first; faint Gaussians put into the top hand's sweep
    send it down the list."""
    import torch

    from grasp.scene_grasps import (
        SCENE_GRASP_CONFIG,
        SurfaceConfig,
        _rescore_by_pad_sweep,
        propose_on_scene,
    )
    from grasp.synthetic import HANDLE
    from tests.grasp.test_scene_grasps import CAMS

    scene, g, _ = mug
    part = np.flatnonzero(g.labels == HANDLE)
    plane = np.array([0.0, 0.0, 1.0, 0.0])
    cfg = SCENE_GRASP_CONFIG
    off = propose_on_scene(
        scene,
        part,
        camera_positions=CAMS,
        table_plane=plane,
        surface=SurfaceConfig(pad_sweep_weight=0.0),
    )
    assert len(off.grasps) >= 2, off.reason
    assert "pad_sweep" not in off.timings
    surface = SurfaceConfig()
    on = propose_on_scene(scene, part, camera_positions=CAMS, table_plane=plane, surface=surface)
    assert "pad_sweep" in on.timings
    scores = [x.score for x in on.grasps]
    assert scores == sorted(scores, reverse=True)
    w_hand = sum(
        getattr(cfg, f"weight_{k}")
        for k in ("antipodal", "support", "centring", "vertical", "purity")
    )
    # The same hands, each scored by the formula with its own sweep's mass.
    means = scene.means.numpy().astype(np.float64)
    other = np.ones(len(means), bool)
    other[part] = False
    other &= means[:, 2] > surface.table_band_m
    sigma = np.exp(scene.log_scales.numpy().max(1))
    for x in off.grasps:
        match = [y for y in on.grasps if np.allclose(y.T_world_grasp, x.T_world_grasp)]
        assert len(match) == 1
        m = pad_sweep_mass(
            x.T_world_grasp[None],
            x.contacts[None],
            means[other],
            sigma[other],
            scene.opacities.numpy()[other],
        ).max()
        clear = 1.0 - min(1.0, m / surface.pad_sweep_full_mass)
        assert match[0].score == pytest.approx((x.score * w_hand + clear) / (w_hand + 1.0))
    # Faint Gaussians (opacity 0.015, too faint for the surface or the collision check)
    # filling the top hand's left sweep, 3.6 of opacity in all: its term drops to 0.
    top = off.grasps[0]
    T = top.T_world_grasp
    y_c = (np.linalg.inv(T) @ np.r_[top.contacts[0], 1.0])[1]
    gx, gy, gz = np.meshgrid(
        np.linspace(-0.008, 0.008, 5),
        np.linspace(y_c + 0.004, 0.038, 8),
        np.linspace(-0.009, 0.008, 6),
        indexing="ij",
    )
    local = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1)
    extra = torch.as_tensor(local @ T[:3, :3].T + T[:3, 3], dtype=torch.float32)
    n = len(extra)
    sc = scene.clone()
    params = sc.params()
    params.update(
        means=torch.cat([params["means"], extra]),
        quats=torch.cat([params["quats"], torch.tensor([[1.0, 0, 0, 0]]).expand(n, 4)]),
        log_scales=torch.cat([params["log_scales"], torch.full((n, 3), float(np.log(0.003)))]),
        opacity_logits=torch.cat(
            [params["opacity_logits"], torch.full((n,), float(np.log(0.015 / 0.985)))]
        ),
    )
    for k, v in list(params.items()):
        if len(v) != len(params["means"]):
            params[k] = torch.cat([v, v[:1].expand(n, *v.shape[1:])])
    sc.set_params(params)
    arrays = (sc.means.numpy(), sc.log_scales.numpy(), sc.opacities.numpy())
    ranked = _rescore_by_pad_sweep(*arrays, part, off.grasps, plane, cfg, surface)
    moved = next(y for y in ranked if np.allclose(y.T_world_grasp, T))
    assert moved.score == pytest.approx(top.score * w_hand / (w_hand + 1.0))
    before = next(y for y in on.grasps if np.allclose(y.T_world_grasp, T))
    assert moved.score < before.score - 0.05  # its sweep was clear before
    assert [y.score for y in ranked] == sorted((y.score for y in ranked), reverse=True)
    with pytest.raises(ValueError, match="pad_sweep"):
        SurfaceConfig(pad_sweep_full_mass=0.0)
