"""Placing on another object: the spot on a receptacle (``app.place.spot_on``: on top,
refused as too small, occupied, not flat, absent), the spot check against a support surface
other than the table, and ``Engine.plan_place_on`` on a fake arm (the receptacle's query
leaves the operator's selection as it was)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.engine import QueryResult, VerbRefusedError
from app.place import PlaceConfig, bottom_z, check_spot, place_motion, spot_on
from app.sources import TableInfo
from grasp import GraspResult
from splat.query import Selection
from tests.app.test_engine_tasks import _cylinder, _top_down_grasp, engine  # noqa: F401

TABLE = TableInfo(center_xy_m=(0.5, 0.0), size_xy_m=(0.9, 0.8), height_m=0.0)
PAN_XY = (0.45, -0.05)


def _disc(xy, radius_m, z_m, step_m=0.005):
    g = np.arange(-radius_m, radius_m + 1e-9, step_m)
    gx, gy = np.meshgrid(g, g)
    keep = gx**2 + gy**2 <= radius_m**2
    return np.stack([xy[0] + gx[keep], xy[1] + gy[keep], np.full(keep.sum(), z_m)], 1)


def _pan(xy=PAN_XY):
    """A pan head: a floor 6 mm up, a 3.5 cm rim at 8.5 cm."""
    return np.concatenate([_disc(xy, 0.082, 0.006), _cylinder(xy, 0.085, 0.035, n=800)])


def _box(xy, size_m, height_m, step_m=0.005):
    g = np.arange(-size_m / 2, size_m / 2 + 1e-9, step_m)
    gx, gy = np.meshgrid(g, g)
    top = np.stack([xy[0] + gx.ravel(), xy[1] + gy.ravel(), np.full(gx.size, height_m)], 1)
    sides = _cylinder(xy, size_m / 2, height_m, n=200)  # near enough for a footprint
    return np.concatenate([top, sides])


BLOCK = _box((0.3, 0.2), 0.06, 0.05)  # held, where it stood when grasped


def test_a_block_goes_on_the_pan_floor_inside_the_rim():
    spot = spot_on(_pan(), BLOCK, name="block", receptacle="pan")
    assert not isinstance(spot, str), spot
    x, y, z = spot
    assert np.hypot(x - PAN_XY[0], y - PAN_XY[1]) < 0.02  # the middle, not the rim
    assert z == pytest.approx(0.006, abs=1e-6)  # the floor's height, not the rim's
    M = place_motion(BLOCK, x, y, None, z_m=z)
    moved = BLOCK @ M[:3, :3].T + M[:3, 3]
    assert bottom_z(moved) == pytest.approx(z)
    np.testing.assert_allclose(moved[:, :2].mean(0), (x, y))
    # The pan's own Gaussians left out, nothing else occupies it; on its floor, not the table.
    assert check_spot(moved, np.zeros((0, 3)), np.zeros(0), TABLE, support_z_m=z) is None
    raised = moved + np.array([0.0, 0.0, 0.05])
    why = check_spot(raised, np.zeros((0, 3)), np.zeros(0), TABLE, support_z_m=z, support="pan")
    assert "+5.0 cm from the top of the pan" in why and "would not rest on it" in why


def test_a_block_on_a_block_top_is_too_small_for_a_mug():
    mug = _cylinder((0.3, 0.2), 0.04, 0.10)
    why = spot_on(_box((0.5, 0.1), 0.06, 0.05), mug, name="mug", receptacle="block")
    assert isinstance(why, str) and "the block is too small for the mug" in why
    # A block fits on a wider box (with the 2 cm margin), at the height of its top.
    assert "too small" in spot_on(_box((0.5, 0.1), 0.06, 0.05), BLOCK)
    wide = spot_on(_box((0.5, 0.1), 0.13, 0.05), BLOCK)
    assert not isinstance(wide, str), wide
    assert np.hypot(wide[0] - 0.5, wide[1] - 0.1) < 0.011 and wide[2] == pytest.approx(0.05)


def test_a_pan_with_something_in_it_is_occupied_and_faint_floaters_are_not():
    screw = _cylinder((PAN_XY[0], PAN_XY[1]), 0.05, 0.03, n=600)  # fills the middle
    why = spot_on(_pan(), BLOCK, screw, np.ones(len(screw)), receptacle="pan")
    assert isinstance(why, str) and "every flat spot on the pan is occupied" in why
    spot = spot_on(_pan(), BLOCK, screw, np.full(len(screw), 0.1))
    assert not isinstance(spot, str), spot


def test_a_stepped_top_is_not_flat_and_an_absent_receptacle_is_named():
    low = _box((0.5, 0.0), 0.13, 0.02)  # a 4 cm step across its middle
    step = low[low[:, 0] > 0.5] + np.array([0.0, 0.0, 0.04])
    stepped = np.concatenate([low[low[:, 0] <= 0.5], step])
    why = spot_on(stepped, BLOCK, receptacle="step")
    assert isinstance(why, str) and "no flat spot on the step" in why, why
    why = spot_on(np.zeros((0, 3)), BLOCK, receptacle="drawer")
    assert "the drawer has no Gaussians" in why
    with pytest.raises(ValueError, match="held_points must be"):
        spot_on(_pan(), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="cell_m must be > 0"):
        PlaceConfig(cell_m=0)


def test_engine_plan_place_on_puts_the_mug_in_the_pan_and_keeps_the_selection(
    engine,  # noqa: F811
    monkeypatch,
):
    """The fake scene's second cylinder stands in for a pan: a floor and rim at its place."""
    eng = engine
    pan = _pan((0.36, -0.12))  # beside the box of the fake scene
    n0 = len(eng.scene)
    grown = torch.cat([eng.scene.means, torch.as_tensor(pan, dtype=torch.float32)])
    from splat.scene import GaussianScene

    eng.scene = GaussianScene(grown, opacity_logits=torch.full((len(grown),), 2.0))
    pan_idx = torch.arange(n0, len(grown))

    class PanQuery:
        def object(self, text, negatives=(), instance=None):
            if text != "pan":
                return Selection.nothing("nothing scored above the threshold", text=text)
            return Selection(pan_idx, torch.ones(len(pan_idx)), text=text)

    monkeypatch.setattr(eng, "_query_obj", lambda: PanQuery())
    sel = Selection(eng.mug_idx, torch.ones(len(eng.mug_idx)), text="mug")
    qr = QueryResult("mug", "", sel, None, (), eng.scene_version)
    with eng._lock:
        eng.query_result = qr
        eng.grasps = GraspResult([_top_down_grasp((0.5, 0.12))])
    plans = eng.plan_chain([("plan_grasp", {"index": 0}), ("plan_place_on", {"text": "pan"})])
    place = plans[1].plan
    assert place.kind == "place" and "place plan for mug on pan" in plans[1].description
    M = np.asarray(place.meta["T_world_object_motion"])
    mug = eng.scene.means[eng.mug_idx].numpy().astype(np.float64)
    moved = mug @ M[:3, :3].T + M[:3, 3]
    assert np.hypot(*(moved[:, :2].mean(0) - (0.36, -0.12))) < 0.03
    assert bottom_z(moved) == pytest.approx(0.006, abs=1e-3)  # on the floor, inside the rim
    assert eng.query_result is qr  # the operator's selection is the mug still
    with pytest.raises(VerbRefusedError, match=r"step 2 \(plan_place_on\): .*nothing selected"):
        eng.plan_chain([("plan_grasp", {"index": 0}), ("plan_place_on", {"text": "plate"})])
    with pytest.raises(VerbRefusedError, match="plan_place_on: the hand is empty"):
        eng.submit("plan_place_on", text="pan")


def test_the_command_line_asks_for_place_on_and_refuses_it_with_another_place():
    from app.cli import build_parser
    from app.commands.execute import task_steps

    parser = build_parser()
    base = ["execute", "seed:0", "--object", "mug", "--part", "handle"]
    args = parser.parse_args([*base, "--place-on", "pan", "--home"])
    assert task_steps(args) == [
        ("plan_grasp", {"index": 0}),
        ("plan_place_on", {"text": "pan"}),
        ("plan_home", {}),
    ]
    with pytest.raises(SystemExit):  # one place only
        parser.parse_args([*base, "--place-on", "pan", "--place-at", "0.4,0.1"])
    with pytest.raises(ValueError, match="--place-on: the text is empty"):
        task_steps(parser.parse_args([*base, "--place-on", " "]))
    with pytest.raises(ValueError, match="takes no --place-at/--place-on"):
        task_steps(parser.parse_args([*base, "--place-on", "pan", "--open-m", "0.1"]))
