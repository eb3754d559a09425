"""An empty proposal names the stage that dropped every hand, its numbers and the setting
to try; the suggested value, applied, really gives grasps (as many as it says)."""

from __future__ import annotations

import numpy as np
import pytest

from grasp import GraspConfig, propose_grasps
from grasp.explain import with_setting
from grasp.synthetic import synthetic_box

BOX, BOX_NORMALS = synthetic_box((0.05, 0.05, 0.05), 0.004)  # 5 cm, resting on z = 0
ALL = np.ones(len(BOX), bool)


def applied(r, config: GraspConfig, **kw):
    """The proposal again with the result's suggestion applied."""
    tip = r.suggestion
    assert tip is not None, r.reason
    assert f"({tip.setting})" in r.reason and tip.what == "grasps"
    again = propose_grasps(config=with_setting(config, tip.setting, tip.suggested), **kw)
    assert len(again.grasps) == tip.keeps > 0, again.reason  # honest: what it said
    return again


def test_too_wide_for_the_hand_suggests_an_opening_that_fits() -> None:
    pts, nrm = synthetic_box((0.12, 0.12, 0.12), 0.006)
    cfg = GraspConfig()
    kw = {"means": pts, "part_mask": np.ones(len(pts), bool), "normals": nrm}
    r = propose_grasps(**kw, config=cfg)
    assert not r.grasps and r.stage == "antipodal" and r.counts["antipodal"] == 0
    assert r.reason.startswith(
        "the part is too wide for the hand: 120 mm across at its narrowest, the hand opens "
        "80 mm (GripperConfig.max_opening_m)"
    )
    assert "no grasp is antipodal within the 20.0° friction cone" in r.reason
    assert r.suggestion.setting == "GripperConfig.max_opening_m"
    assert r.suggestion.current == 0.08 and 0.12 < r.suggestion.suggested <= 0.15
    assert "use a hand that opens 140 mm" in r.reason
    applied(r, cfg, **kw)
    out = r.to_dict()
    assert out["stage"] == "antipodal" and out["suggestion"]["suggested"] == 0.14


def test_no_antipodal_pair_suggests_the_friction_cone_that_admits_one() -> None:
    rng = np.random.default_rng(0)
    rough = BOX_NORMALS + rng.normal(0, 0.3, BOX_NORMALS.shape)
    rough /= np.linalg.norm(rough, axis=1, keepdims=True)
    cfg = GraspConfig(friction_deg=2.0)
    kw = {"means": BOX, "part_mask": ALL, "normals": rough}
    r = propose_grasps(**kw, config=cfg)
    assert not r.grasps and r.stage == "antipodal"
    assert r.counts["antipodal"] == 0 and r.counts["enough_points"] > 0
    assert f"of the {r.counts['enough_points']} hands that hold the part" in r.reason
    tip = r.suggestion
    assert tip.setting == "GraspConfig.friction_deg" and 2.0 < tip.suggested < 10.0
    assert f"widen the friction cone to {tip.suggested:g}°" in r.reason
    assert all(g.antipodal for g in applied(r, cfg, **kw).grasps)


def test_all_in_collision_names_the_margin_and_suggests_a_smaller_one() -> None:
    cfg = GraspConfig(collision_margin_m=0.03)  # the fingers, grown 3 cm, fit nowhere
    kw = {"means": BOX, "part_mask": ALL, "normals": BOX_NORMALS}
    r = propose_grasps(**kw, config=cfg)
    assert not r.grasps and r.stage == "collision" and r.counts["collision_free"] == 0
    assert f"every one of the {r.counts['approach_ok']} hands tried collides" in r.reason
    assert "margin of 30 mm" in r.reason and "too wide" not in r.reason
    assert r.suggestion.setting == "GraspConfig.collision_margin_m"
    assert r.suggestion.suggested < 0.03
    applied(r, cfg, **kw)


def test_a_suggestion_that_would_not_give_grasps_is_not_made() -> None:
    # Only the bottom face, approached from above within 1° of down: no frame allows it,
    # and allowing the steeper ones still gives no grasp (they come through the box).
    cfg = GraspConfig(max_approach_angle_deg=1.0)
    r = propose_grasps(BOX, BOX[:, 2] < 0.001, normals=BOX_NORMALS, config=cfg)
    assert not r.grasps and r.stage == "approach" and r.counts["approach_ok"] == 0
    assert "within 1.0° of down (GraspConfig.max_approach_angle_deg)" in r.reason
    assert r.suggestion is None and "no single setting changes that" in r.reason
    assert "still gives no grasp" in r.reason


@pytest.mark.parametrize(
    "setting, strict",
    [("GraspConfig.min_points", 5000), ("GraspConfig.open_clearance_m", 0.03)],
)
def test_closing_region_names_the_setting_and_suggests_a_value(setting, strict) -> None:
    cfg = with_setting(GraspConfig(), setting, strict)
    kw = {"means": BOX, "part_mask": ALL, "normals": BOX_NORMALS}
    r = propose_grasps(**kw, config=cfg)
    assert not r.grasps and r.stage == "closing region" and r.counts["enough_points"] == 0
    assert f"the {r.counts['above_table']} collision-free hands above the table" in r.reason
    assert r.suggestion.setting == setting and r.suggestion.suggested < strict
    applied(r, cfg, **kw)


def test_all_below_the_table_suggests_less_clearance() -> None:
    cfg = GraspConfig(table_clearance_m=0.06)  # higher than the 5 cm box
    kw = {"means": BOX, "part_mask": ALL, "normals": BOX_NORMALS, "table_plane": [0, 0, 1, 0]}
    r = propose_grasps(**kw, config=cfg)
    assert not r.grasps and r.stage == "table" and r.counts["above_table"] == 0
    assert f"{r.counts['collision_free']} would go below the table (clearance 60 mm" in r.reason
    assert r.suggestion.setting == "GraspConfig.table_clearance_m"
    applied(r, cfg, **kw)


def test_an_empty_part_names_its_stage_and_suggests_nothing() -> None:
    r = propose_grasps(BOX, np.zeros(len(BOX), bool))
    assert r.stage == "part" and r.suggestion is None and "no points" in r.reason
    assert r.to_dict()["suggestion"] is None


def test_grasp_json_prints_the_stage_and_the_suggestion(tmp_path, capsys) -> None:
    import json

    from app.cli import main
    from grasp.cloud import write_ply

    pts, _ = synthetic_box((0.12, 0.12, 0.12), 0.006)
    path = write_ply(tmp_path / "crate.ply", pts)
    assert main(["grasp", str(path), "--samples", "100", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["grasps"] == [] and "too wide for the hand" in out["reason"]
    assert out["stage"] == "collision"  # normals from the points: no hand fits round it
    tip = out["suggestion"]
    assert tip["setting"] == "GripperConfig.max_opening_m" and tip["current"] == 0.08
    assert tip["suggested"] > 0.12 and tip["keeps"] > 0 and tip["what"] == "grasps"
