"""Grasps on a synthetic mug handle and a box: on the part, collision-free, antipodal."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from grasp import FRANKA_HAND, GraspConfig, T_flange_grasp, gripper_boxes, propose_grasps
from grasp.gripper import BOX_NAMES, gripper_asset
from grasp.sampler import table_distances
from grasp.synthetic import BODY, HANDLE, TABLE, synthetic_box, synthetic_mug

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def mug():
    return synthetic_mug(6000, seed=0)


@pytest.fixture(scope="module")
def handle_result(mug):
    return propose_grasps(
        mug.points, mug.labels == HANDLE, normals=mug.normals, table_plane=[0, 0, 1, 0]
    )


def _inside_any_box(points, T, opening=None):
    local = (points - T[:3, 3]) @ T[:3, :3]
    inside = np.zeros(len(points), bool)
    for c, h in gripper_boxes(FRANKA_HAND, opening):
        inside |= np.all(np.abs(local - c) <= h, axis=1)
    return inside


def test_handle_grasps_close_on_the_handle(mug, handle_result):
    r = handle_result
    assert r.grasps, r.reason
    handle = cKDTree(mug.points[mug.labels == HANDLE])
    for g in r.grasps[:5]:
        d, _ = handle.query(g.contacts)
        assert d.max() < 0.005
        assert 0.0 < g.width_m <= FRANKA_HAND.max_opening_m
        assert g.n_part_points >= GraspConfig().min_points
    scores = [g.score for g in r.grasps]
    assert scores == sorted(scores, reverse=True)


def test_no_box_touches_table_or_body(mug, handle_result):
    others = mug.points[(mug.labels == TABLE) | (mug.labels == BODY)]
    for g in handle_result.grasps:
        assert not _inside_any_box(others, g.T_world_grasp).any()
        assert not _inside_any_box(mug.points, g.T_world_grasp).any()  # handle too (open)
    T = np.stack([g.T_world_grasp for g in handle_result.grasps])
    assert table_distances(T, np.array([0, 0, 1.0, 0]), GraspConfig()).min() >= 0


def test_hands_are_centred_on_what_lies_between_the_pads(mug, handle_result):
    from dataclasses import replace

    def offsets(result):  # |midpoint of the contacts| along each hand's closing axis [m]
        return np.array(
            [
                abs((g.contacts.mean(0) - g.T_world_grasp[:3, 3]) @ g.T_world_grasp[:3, 1])
                for g in result.grasps
            ]
        )

    raw = propose_grasps(
        mug.points,
        mug.labels == HANDLE,
        normals=mug.normals,
        table_plane=[0, 0, 1, 0],
        config=replace(GraspConfig(), recentre=False),
    )
    centred, placed = offsets(handle_result), offsets(raw)
    assert np.median(placed) > 0.002  # the sampled placements are ~7 mm apart
    assert np.median(centred) < 0.001 and np.mean(centred < 0.001) > 0.8


def test_approach_preference_is_honoured(mug):
    for deg in (45.0, 25.0):
        cfg = GraspConfig(max_approach_angle_deg=deg)
        r = propose_grasps(mug.points, mug.labels == HANDLE, normals=mug.normals, config=cfg)
        assert r.grasps, r.reason
        angles = [np.degrees(np.arccos(-g.approach[2])) for g in r.grasps]
        assert max(angles) <= deg + 1e-6
    tilted = GraspConfig(up=(1.0, 0.0, 0.0))  # 'down' is -x: approach from the handle side
    r = propose_grasps(mug.points, mug.labels == HANDLE, normals=mug.normals, config=tilted)
    assert r.grasps and all(g.approach[0] < -np.cos(np.radians(45)) for g in r.grasps)


def test_gaussian_normals_path(mug):
    r = propose_grasps(
        mug.points,
        mug.labels == HANDLE,
        quats=mug.quats,
        log_scales=mug.log_scales,
        camera_positions=[[0.3, 0.0, 0.4]],
    )
    assert r.grasps, r.reason


def test_box_grasps_are_antipodal():
    pts, nrm = synthetic_box((0.05, 0.05, 0.05), 0.004)
    r = propose_grasps(pts, np.ones(len(pts), bool), normals=nrm, table_plane=[0, 0, 1, 0.0005])
    assert r.grasps, r.reason
    tree = cKDTree(pts)
    for g in r.grasps[:10]:
        y = g.closing_axis
        # Contacts sit on two opposite faces whose normals are along the closing axis.
        _, i = tree.query(g.contacts)
        assert abs(nrm[i[0]] @ y) > np.cos(np.radians(20))
        assert nrm[i[0]] @ nrm[i[1]] < -0.99
        assert abs(g.width_m - 0.05) < 0.006


def test_gripper_geometry_and_asset():
    boxes = gripper_boxes()
    assert len(boxes) == len(BOX_NAMES)
    palm_c, palm_h = boxes[0]
    np.testing.assert_allclose(palm_c[2] + palm_h[2], -FRANKA_HAND.palm_to_tcp_m)
    left_c, left_h = boxes[1]
    np.testing.assert_allclose(left_c[1] - left_h[1], FRANKA_HAND.max_opening_m / 2)
    T = T_flange_grasp()
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.1034])
    np.testing.assert_allclose(T[:3, 0], [np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0], atol=1e-12)
    asset = json.loads((REPO / "static" / "gripper" / "franka_hand.json").read_text())
    assert asset == json.loads(json.dumps(gripper_asset())), (
        "static/gripper/franka_hand.json is out of date: rewrite it as "
        "json.dumps(gripper_asset(), indent=2) + a newline"
    )


def test_open_clearance_drops_hands_that_use_the_whole_opening():
    """A 72 x 40 mm block fits the 80 mm opening only across its short side once 5 mm must
    stay free beside it; without that room both sides are grasped."""
    from dataclasses import replace

    pts, nrm = synthetic_box((0.072, 0.04, 0.05), 0.004)
    part = np.ones(len(pts), bool)
    plane = [0, 0, 1, 0.0005]
    cfg = GraspConfig()
    loose = propose_grasps(pts, part, normals=nrm, table_plane=plane, config=cfg)
    assert any(g.width_m > 0.07 for g in loose.grasps)
    roomy = replace(cfg, open_clearance_m=0.005)
    strict = propose_grasps(pts, part, normals=nrm, table_plane=plane, config=roomy)
    assert strict.grasps, strict.reason
    assert all(g.width_m <= 0.07 for g in strict.grasps)
    assert strict.counts["enough_points"] < loose.counts["enough_points"]
    with pytest.raises(ValueError, match="open_clearance_m"):
        GraspConfig(open_clearance_m=0.05)
