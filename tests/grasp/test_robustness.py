"""Empty input and empty results carry a reason; bad input names the argument."""

from __future__ import annotations

import numpy as np
import pytest

from grasp import GraspConfig, propose_grasps
from grasp.synthetic import synthetic_box


def test_empty_scene():
    r = propose_grasps(np.zeros((0, 3)), np.zeros(0, dtype=bool))
    assert r.grasps == [] and "no points" in r.reason
    assert r.counts["part_points"] == 0 and r.counts["returned"] == 0


def test_empty_part_and_empty_indices():
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (200, 3))
    for mask in (np.zeros(200, dtype=bool), np.array([], dtype=np.int64)):
        r = propose_grasps(pts, mask)
        assert not r.grasps and r.reason


def test_single_point_part():
    pts = np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3))
    r = propose_grasps(pts, np.array([3]))
    assert not r.grasps and r.reason  # a lone point is not graspable, and must not crash


def test_too_wide_object_says_why():
    pts, nrm = synthetic_box((0.12, 0.12, 0.12), 0.006)  # wider than the 8 cm opening
    r = propose_grasps(pts, np.ones(len(pts), bool), normals=nrm)
    assert not r.grasps
    # Opposite faces are 12 cm apart: the hands that fit close across an edge or a corner,
    # where the two contacts' normals are far from opposed.
    friction_deg = GraspConfig().friction_deg
    assert r.reason.startswith("the part is too wide for the hand: 120 mm across")
    assert f"no grasp is antipodal within the {friction_deg}° friction cone" in r.reason
    assert r.stage == "antipodal"  # the opening to try: tests/grasp/test_empty_reasons.py


def test_no_allowed_approach():
    pts, nrm = synthetic_box()
    cfg = GraspConfig(up=(0.0, 0.0, 1.0), max_approach_angle_deg=1e-3, num_orientations=2)
    r = propose_grasps(pts, pts[:, 2] < 0.001, normals=nrm, config=cfg)  # bottom face only
    assert not r.grasps and r.reason


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"means": np.zeros((5, 2)), "part_mask": np.ones(5, bool)}, "means"),
        ({"means": np.full((5, 3), np.nan), "part_mask": np.ones(5, bool)}, "means"),
        ({"means": np.zeros((5, 3)), "part_mask": np.ones(4, bool)}, "part_mask"),
        ({"means": np.zeros((5, 3)), "part_mask": np.array([7])}, "part_mask"),
        (
            {"means": np.zeros((5, 3)), "part_mask": np.ones(5, bool), "normals": np.zeros((4, 3))},
            "normals",
        ),
        (
            {"means": np.zeros((5, 3)), "part_mask": np.ones(5, bool), "quats": np.zeros((5, 4))},
            "log_scales",
        ),
        (
            {"means": np.zeros((5, 3)), "part_mask": np.ones(5, bool), "table_plane": [0, 1]},
            "table_plane",
        ),
    ],
)
def test_bad_input_names_the_argument(kwargs, word):
    with pytest.raises(ValueError, match=word):
        propose_grasps(**kwargs)


def test_bad_config():
    with pytest.raises(ValueError, match="num_samples"):
        GraspConfig(num_samples=0)
