"""The motion preview on the operator's page: each client's own ghost FR3, posed along the
plan shown, scrubbed and played by that client alone, cleared when the plan goes stale or
is approved. The page runs in-process on a real viser server over the engine of
test_engine_chains (the fake arm, the mug selected, one grasp proposed); the clients are
tests/app/hostile_client.py's, viewers both (the page has a passcode)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import viser.transforms as vtf

from tests.app.hostile_client import settle
from tests.app.test_engine_chains import chain_engine
from tests.app.test_ui_roles import open_page


@pytest.fixture
def page(tmp_path):
    eng = chain_engine()
    with open_page(tmp_path, eng) as ui:
        ui.ghosts.config = replace(ui.ghosts.config, play_hz=200.0)  # a play in a second
        yield ui, eng


def _ghost_T_world_tcp(page_) -> np.ndarray:  # [4, 4] the ghost's hand as drawn
    """The TCP of the ghost's URDF (fr3.urdf's hulls, drawn) at the joints it was posed
    with, in the world by its base frame as sent."""
    ghost = page_.ghost
    urdf = ghost.urdf._urdf
    urdf.update_cfg(ghost._last)
    T_base = np.eye(4)
    T_base[:3, :3] = vtf.SO3(np.asarray(ghost.base.wxyz)).as_matrix()
    T_base[:3, 3] = ghost.base.position
    return T_base @ urdf.get_transform("fr3_hand_tcp", urdf.base_link, collision_geometry=True)


def _pages(ui, *clients):
    settle(lambda: all(c.client_id in ui.ghosts._pages for c in clients), what="the ghosts")
    return [ui.ghosts._pages[c.client_id] for c in clients]


def test_each_client_scrubs_and_plays_its_own_ghost_and_the_robot_stays(page):
    ui, eng = page
    a, b = ui.connect(), ui.connect()
    q_arm = eng.source.robot.q.copy()
    prepared = eng.plan_grasp(0)
    pv = prepared.preview
    assert pv is not None and pv.plan_hash == prepared.plan_hash
    assert "Motion preview: " in ui.plan_md.content
    pa, pb = _pages(ui, a, b)
    # Drawn at the plan's end: the ghost's hand is where the plan's last move puts it.
    plan = prepared.plan
    T_last = plan.T_world_base @ plan.moves[-1].T_base_ee
    for p in (pa, pb):
        assert p.slider.value == len(pv.poses) - 1
        np.testing.assert_allclose(_ghost_T_world_tcp(p), T_last, atol=2e-3)
        assert p.ghost._last[7] == pytest.approx(pv.poses[-1].width_m / 2)  # closed on it
    # Client a scrubs to the start (a viewer may: it is its own input); b's ghost stays.
    a.update(a.own_input("Preview step"), {"value": 0})
    settle(lambda: pa.sample == 0, what="a's ghost at the start")
    np.testing.assert_allclose(pa.ghost._last[:7], q_arm)
    assert pb.sample == len(pv.q_path) - 1
    # a plays it: through every sample to the end, the slider following.
    a.press(a.own_input("Play the plan"))
    settle(lambda: pa.sample == len(pv.q_path) - 1 and not pa.playing, what="the play's end")
    assert pa.slider.value == len(pv.poses) - 1
    np.testing.assert_allclose(_ghost_T_world_tcp(pa), T_last, atol=2e-3)
    np.testing.assert_array_equal(eng.source.robot.q, q_arm)  # the ghost moved nothing
    # Approved, the plan runs: the ghosts go, and the page says so.
    result = eng.execute(prepared.plan_hash)
    settle(lambda: not ui.ghosts._pages, what="the ghosts cleared")
    assert "motion preview was cleared: the plan was approved" in ui.overlay_md.content
    # The fake arm followed the plan with the same IK: it ended where the preview did.
    assert result.ok
    np.testing.assert_allclose(eng.source.robot.q, pv.poses[-1].q_rad, atol=2e-2)


def test_a_stale_plan_takes_its_ghost_away_and_a_client_joining_gets_one(page):
    ui, eng = page
    prepared = eng.plan_grasp(0)
    late = ui.connect()  # after the plan: its page gets the ghost too
    (p,) = _pages(ui, late)
    assert p.preview.plan_hash == prepared.plan_hash
    eng._scene_changed("a test moved the mug")
    settle(lambda: not ui.ghosts._pages and ui.ghosts.shown is None, what="the ghost cleared")
    assert "motion preview was cleared: the plan it showed is no longer the plan" in (
        ui.overlay_md.content
    )
