"""The vectorised sampler against the loop reference: same hands, same scores."""

from __future__ import annotations

import numpy as np

from grasp.config import GraspConfig
from grasp.frames import normal_covariances
from grasp.reference import LoopHands, normal_covariances_loop, propose_grasps_reference
from grasp.sampler import FastHands, prepare, propose_grasps
from grasp.synthetic import synthetic_mug

CFG = GraspConfig(
    num_samples=8,
    num_orientations=4,
    num_placements=5,
    min_points=2,
    max_approach_angle_deg=None,
    voxel_m=0.0,
)


def _scene():
    sc = synthetic_mug(700, body_radius_m=0.025, handle_radius_m=0.025, seed=3)
    return sc, sc.labels > 0


def _problem():
    """The sampler's prepared problem on :func:`_scene` (samples, frames, clouds)."""
    sc, part = _scene()
    pb, _, reason = prepare(
        sc.points,
        part,
        normals=sc.normals,
        quats=None,
        log_scales=None,
        camera_positions=None,
        config=CFG,
        rng=np.random.default_rng(0),
        timings={},
    )
    assert reason is None
    return pb


def test_covariances_match_loops():
    sc, part = _scene()
    c = sc.points[part][:20]
    fast = normal_covariances(sc.points[part], sc.normals[part], c, 0.01)
    slow = normal_covariances_loop(sc.points[part], sc.normals[part], c, 0.01)
    np.testing.assert_allclose(fast, slow, atol=1e-12)


def test_hand_push_and_closing_region_match_loops():
    pb = _problem()
    fast, slow = FastHands(pb), LoopHands(pb)
    a_fast, a_slow = fast.advance(), slow.advance()
    np.testing.assert_array_equal(np.isnan(a_fast), np.isnan(a_slow))
    np.testing.assert_allclose(a_fast[~np.isnan(a_fast)], a_slow[~np.isnan(a_slow)], atol=1e-12)
    hands = np.argwhere(np.isfinite(a_fast))
    assert len(hands) > 10  # the test means something
    adv = a_fast[tuple(hands.T)]
    sf, ss = fast.closing_stats(hands, adv), slow.closing_stats(hands, adv)
    for name in ("n_part", "n_all"):
        np.testing.assert_array_equal(getattr(sf, name), getattr(ss, name))
    for name in ("y_min", "y_max", "c_left", "c_right", "n_left", "n_right"):
        np.testing.assert_allclose(getattr(sf, name), getattr(ss, name), atol=1e-9)
    for name in ("part_left", "part_right"):
        np.testing.assert_allclose(getattr(sf, name), getattr(ss, name), atol=1e-12)


def test_full_pipeline_same_grasps_and_scores():
    sc, part = _scene()
    a = propose_grasps(sc.points, part, normals=sc.normals, config=CFG)
    b = propose_grasps_reference(sc.points, part, normals=sc.normals, config=CFG)
    assert a.counts == b.counts
    assert a.grasps, a.reason
    assert len(a.grasps) == len(b.grasps)
    for ga, gb in zip(a.grasps, b.grasps, strict=True):
        np.testing.assert_allclose(ga.T_world_grasp, gb.T_world_grasp, atol=1e-9)
        assert abs(ga.score - gb.score) < 1e-9
        assert abs(ga.width_m - gb.width_m) < 1e-9


def test_pipeline_with_purity_and_fallback_matches_reference():
    """The scene-mode knobs (part share between the pads, non-antipodal fallback) are
    shared stages: both implementations still return the same grasps."""
    from dataclasses import replace

    sc, part = _scene()
    cfg = replace(
        CFG,
        min_part_fraction=0.5,
        weight_purity=0.5,
        friction_deg=0.01,  # nothing is antipodal: the fallback ranks by alignment
        non_antipodal_fallback=True,
    )
    a = propose_grasps(sc.points, part, normals=sc.normals, config=cfg)
    b = propose_grasps_reference(sc.points, part, normals=sc.normals, config=cfg)
    assert a.counts == b.counts
    assert a.counts["antipodal"] == 0
    assert a.grasps, a.reason
    assert not any(g.antipodal for g in a.grasps)
    for ga, gb in zip(a.grasps, b.grasps, strict=True):
        np.testing.assert_allclose(ga.T_world_grasp, gb.T_world_grasp, atol=1e-9)
        assert abs(ga.score - gb.score) < 1e-9
    off = propose_grasps(
        sc.points, part, normals=sc.normals, config=replace(cfg, non_antipodal_fallback=False)
    )
    assert not off.grasps and "antipodal" in off.reason


def test_fallback_hands_follow_every_antipodal_one():
    """With the fallback on and some hands inside the cone, the ones outside it come after
    them (flagged), in both implementations; with it off, only the antipodal ones."""
    from dataclasses import replace

    sc, part = _scene()
    cfg = replace(CFG, friction_deg=8.0, non_antipodal_fallback=True, max_grasps=200)
    a = propose_grasps(sc.points, part, normals=sc.normals, config=cfg)
    b = propose_grasps_reference(sc.points, part, normals=sc.normals, config=cfg)
    assert 0 < a.counts["antipodal"] < a.counts["enough_points"], a.counts
    flags = [g.antipodal for g in a.grasps]
    assert True in flags and False in flags
    assert flags == sorted(flags, reverse=True)  # every antipodal hand first
    assert flags == [g.antipodal for g in b.grasps]
    for ga, gb in zip(a.grasps, b.grasps, strict=True):
        np.testing.assert_allclose(ga.T_world_grasp, gb.T_world_grasp, atol=1e-9)
        assert abs(ga.score - gb.score) < 1e-9
    off = propose_grasps(
        sc.points, part, normals=sc.normals, config=replace(cfg, non_antipodal_fallback=False)
    )
    assert off.grasps and all(g.antipodal for g in off.grasps)
    n = len(off.grasps)  # the same antipodal hands lead, in the same order
    for ga, go in zip(a.grasps[:n], off.grasps, strict=True):
        np.testing.assert_allclose(ga.T_world_grasp, go.T_world_grasp, atol=1e-9)


def test_hand_collision_of_free_poses_matches_loops():
    from grasp.reference import hands_collide_loop
    from grasp.sampler import hand_poses, hands_collide

    pb = _problem()
    # Every sampled hand, at its start and shifted along its closing axis (as re-centring
    # does): a mix of free and colliding poses.
    S, O, P = len(pb.samples), len(pb.phis), len(pb.deltas)
    hands = np.stack(np.meshgrid(np.arange(S), np.arange(O), np.arange(P), indexing="ij"), -1)
    hands = hands.reshape(-1, 3)
    T = hand_poses(pb, hands, np.zeros(len(hands)))
    shifted = T.copy()
    shifted[:, :3, 3] += 0.01 * T[:, :3, 1]
    T = np.concatenate([T, shifted])
    fast, slow = hands_collide(pb, T), hands_collide_loop(pb, T)
    assert 0 < fast.sum() < len(fast)  # the test means something
    np.testing.assert_array_equal(fast, slow)


def _pad_shares(grasp, points, is_part, config):  # -> (left, right) part share of contacts
    from grasp.gripper import closing_region

    lo, hi = closing_region(config.gripper)
    T = grasp.T_world_grasp
    local = (points - T[:3, 3]) @ T[:3, :3]
    inside = np.all((local[:, [0, 2]] >= lo[[0, 2]]) & (local[:, [0, 2]] <= hi[[0, 2]]), 1)
    inside &= (local[:, 1] > lo[1]) & (local[:, 1] < hi[1])
    y, part = local[inside, 1], is_part[inside]
    tol = config.contact_tolerance_m
    return part[y >= y.max() - tol].mean(), part[y <= y.min() + tol].mean()


def _three_walls():
    """Three parallel walls 30 mm apart (normals along y): the outer two are the part, the
    middle one is not. A hand across all three meets the part with both pads; one across an
    outer and the middle wall holds 50 % part between the pads, but one pad meets the
    middle wall first."""
    g = np.stack(np.meshgrid(np.linspace(-0.015, 0.015, 7), np.linspace(0.0, 0.04, 9)), -1)
    g = g.reshape(-1, 2)
    pts, nrm, part = [], [], []
    for y, is_part in ((-0.03, True), (0.0, False), (0.03, True)):
        pts.append(np.c_[g[:, 0], np.full(len(g), y), g[:, 1]])
        nrm.append(np.tile([0.0, 1.0, 0.0], (len(g), 1)))
        part.append(np.full(len(g), is_part))
    return np.concatenate(pts), np.concatenate(nrm), np.concatenate(part)


def test_pads_must_meet_the_part_first():
    """``min_contact_part_fraction``: a hand whose closing region is mostly the part but
    whose pad meets a neighbour first is dropped, in both implementations alike."""
    from dataclasses import replace

    pts, nrm, part = _three_walls()
    loose = replace(
        CFG, num_samples=6, min_part_fraction=0.5, recentre=False, max_grasps=50, nms_distance_m=0.0
    )
    strict = replace(loose, min_contact_part_fraction=0.5)
    before = propose_grasps(pts, part, normals=nrm, config=loose)
    a = propose_grasps(pts, part, normals=nrm, config=strict)
    b = propose_grasps_reference(pts, part, normals=nrm, config=strict)
    assert a.counts == b.counts
    assert a.grasps, a.reason
    mixed = [g for g in before.grasps if min(_pad_shares(g, pts, part, loose)) < 0.5]
    assert mixed  # without the filter, some returned hands meet the middle wall first
    assert a.counts["enough_points"] < before.counts["enough_points"]
    for g in a.grasps:
        assert min(_pad_shares(g, pts, part, strict)) >= 0.5


def test_kernel_warm_up_runs_every_stage():
    """The warm-up reaches the push and the closing region (so their kernels are loaded)."""
    from grasp.sampler import warm_up

    result = warm_up()
    assert result.counts["collision_free"] > 0 and result.counts["above_table"] > 0
