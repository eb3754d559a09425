"""A grasp's card: the terms its score is made of add up to the score, and the geometry
behind them is the grasp's own."""

from __future__ import annotations

import json

import numpy as np
import pytest

from grasp.config import GraspConfig
from grasp.sampler import propose_grasps
from grasp.synthetic import synthetic_box
from grasp.types import SCORE_TERMS


def _weighted(g) -> float:
    w = sum(g.weights.values())
    return sum(g.weights[k] * g.terms[k] for k in g.terms) / w


def test_the_terms_and_weights_give_the_score_and_the_geometry_is_the_grasps():
    pts, nrm = synthetic_box((0.05, 0.04, 0.05))
    cfg = GraspConfig(weight_purity=0.5)  # every term weighs in
    res = propose_grasps(pts, np.ones(len(pts), bool), normals=nrm, config=cfg)
    assert len(res.grasps) >= 3, res.reason
    for g in res.grasps:
        assert tuple(g.terms) == SCORE_TERMS and tuple(g.weights) == SCORE_TERMS
        assert dict(zip(SCORE_TERMS, cfg.score_weights(), strict=True)) == g.weights
        assert all(0.0 <= v <= 1.0 for v in g.terms.values()), g.terms
        assert _weighted(g) == pytest.approx(g.score, abs=1e-12)
        down = np.array([0.0, 0.0, -1.0])
        approach = np.degrees(np.arccos(np.clip(g.approach @ down, -1, 1)))
        assert g.geometry["approach_deg"] == pytest.approx(approach, abs=1e-6)
        assert g.geometry["width_margin_m"] == pytest.approx(0.08 - g.width_m, abs=1e-12)
        # The box's faces are flat: an antipodal grasp's contact normals are within the cone.
        if g.antipodal:
            assert g.geometry["contact_deg"] <= cfg.friction_deg + 1e-9
        assert 0.0 <= g.geometry["pads_on_part"] <= 1.0
    # Ranked best first: the card's numbers order the grasps as the score does.
    scores = [_weighted(g) for g in res.grasps]
    assert scores == sorted(scores, reverse=True)
    # The JSON carries the card as the CLI prints it.
    d = json.loads(json.dumps(res.to_dict(top=1)))["grasps"][0]
    assert set(d["terms"]) == set(SCORE_TERMS) and "contact_deg" in d["geometry"]
