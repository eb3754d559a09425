"""The grasp card shows the grasp's own numbers: each term, its weight, the geometry."""

from __future__ import annotations

import numpy as np

from app.grasp_card import TERM_WORDS, grasp_card_md
from grasp.config import GraspConfig
from grasp.sampler import propose_grasps
from grasp.synthetic import synthetic_box


def test_the_card_lists_each_term_with_its_value_and_weight_and_the_geometry():
    pts, nrm = synthetic_box((0.05, 0.04, 0.05))
    res = propose_grasps(pts, np.ones(len(pts), bool), normals=nrm, config=GraspConfig())
    g = res.grasps[0]
    md = grasp_card_md(g, 0)
    assert md.startswith(f"**grasp #0**: score {g.score:.3f}")
    rows = [ln for ln in md.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    assert len(rows) == len(g.terms)
    for row, (k, v) in zip(rows, g.terms.items(), strict=True):
        words, value, weight = (c.strip() for c in row.strip("|").split("|"))
        assert words == TERM_WORDS[k]
        assert float(value) == round(v, 3) and float(weight) == g.weights[k]
    assert f"approach {g.geometry['approach_deg']:.1f}° off straight down" in md
    assert f"contacts {g.geometry['contact_deg']:.1f}° off the closing line" in md
    assert f"{g.geometry['width_margin_m'] * 1000:.1f} mm of opening left" in md


def test_choosing_a_grasp_on_the_page_shows_its_card(tmp_path):
    from tests.app.hostile_client import settle
    from tests.app.test_engine_chains import MUG_XY, chain_engine
    from tests.app.test_ui_roles import _unlock, open_page

    pts, nrm = synthetic_box((0.05, 0.04, 0.05))
    pts = pts + np.array([*MUG_XY, 0.0])
    res = propose_grasps(pts, np.ones(len(pts), bool), normals=nrm, config=GraspConfig())
    eng = chain_engine()
    eng.grasps = res
    with open_page(tmp_path, eng) as ui:
        op = ui.connect()
        assert _unlock(ui, op) == "operator controls unlocked"
        ui._draw_grasps(res)
        assert ui.card_md.content == ""  # none chosen yet
        option = ui.grasp_choice.options[2]  # "#1 score ...": not the top one
        op.update(ui.grasp_choice, {"value": option})
        settle(lambda: ui.card_md.content.startswith("**grasp #1**"), what="the card")
        assert ui.card_md.content == grasp_card_md(res.grasps[1], 1)
        ui._draw_grasps(None, "a test cleared them")
        assert ui.card_md.content == ""  # the card goes with its grippers
