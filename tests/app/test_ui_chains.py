"""Task chains on the operator's page, driven over the websocket as in test_ui_roles (no
browser), over a real engine on the fake arm of test_engine_chains: the operator queues
steps, sees the chain's plans and approves the chain once or step by step; the chain stops
at a failing step and the page says which and why; a viewer sees the chain but is refused
at every step; a press of a button drawn for another chain, or a stale one, runs nothing."""

from __future__ import annotations

import numpy as np
import pytest

from app.operator_words import plan_goal, plan_steps_md
from tests.app.hostile_client import HostileClient, drain, settle
from tests.app.test_engine_chains import PLACE_XY, chain_engine
from tests.app.test_ui_roles import _notes, _unlock, _wait_notes, open_page

CHAIN = ["Pick (the chosen grasp)", "Place at x, y", "Home"]


@pytest.fixture
def page(tmp_path):
    with open_page(tmp_path, chain_engine()) as ui:
        yield ui, ui.engine


def _chain_button(ui, client: HostileClient):
    """The client's current Approve chain button, as the page holds it (while the page
    swaps it for a new one, the client briefly holds both)."""
    return ui._chain_buttons[client.client_id][0]


def _add(ui, client: HostileClient, name: str) -> None:
    n = len(ui._chain_queue)
    client.update(ui.chain_step, {"value": name})
    client.press(ui.chain_add_button)
    settle(lambda: len(ui._chain_queue) == n + 1, what=f"step {name!r} queued")


def _plan_pick_place_home(ui, eng, op: HostileClient):
    op.update(ui.place_xy, {"value": list(PLACE_XY)})
    drain(ui.server, op)
    for name in CHAIN:
        _add(ui, op, name)
    op.press(ui.chain_plan_button)
    settle(lambda: eng.chain is not None, what="the planned chain")
    chain = eng.chain
    button = f"Approve chain {chain.chain_hash[:12]} & execute"
    settle(lambda: _chain_button(ui, op).label == button, what="its button")
    return chain


def test_the_operator_approves_a_chain_once_and_a_viewer_is_refused_at_each_step(page):
    ui, eng = page
    arm = eng.source.robot
    viewer, op = ui.connect(), ui.connect()
    viewer.update(ui.chain_step, {"value": "Home"})
    for b in (ui.chain_add_button, ui.chain_undo_button, ui.chain_clear_button):
        viewer.press(b)
    viewer.press(ui.chain_plan_button)
    refusals = _wait_notes(ui, viewer, 5, "Not allowed")
    assert all("only the operator may" in r for r in refusals), refusals
    assert ui._chain_queue == [] and ui.chain_step.value == "Open drawer"

    assert _unlock(ui, op) == "operator controls unlocked"
    # The place point is typed as two numbers (or shift+clicked); anything else is refused.
    for bad in ([0.4, "x"], [0.4], [0.4, float("nan")]):
        op.update(ui.place_xy, {"value": bad})
    assert len(_wait_notes(ui, op, 3, "Refused")) == 3 and tuple(ui.place_xy.value) == (0.5, 0.0)
    _add(ui, op, "Release")
    op.press(ui.chain_undo_button)  # queued by mistake
    settle(lambda: ui._chain_queue == [], what="the step removed")
    chain = _plan_pick_place_home(ui, eng, op)
    queued = "pick the top grasp #0 → place at (0.450, 0.200) m, its yaw kept → home"
    assert queued in ui.chain_md.content
    # Every step's plan is shown, as the grasp plan is (all pages see the one panel).
    assert f"planned chain `{chain.chain_hash[:12]}` (3 steps)" in ui.chain_md.content
    for step in chain.steps:
        assert f"`{step.plan_hash[:12]}`" in ui.chain_md.content
        assert plan_goal(step.plan) in ui.chain_md.content
        assert plan_steps_md(step.plan) in ui.chain_md.content  # wraps: no code block
    assert "chain step 1/3: grasp plan" in ui.plan_md.content

    # The viewer's own Approve buttons run nothing, and the chain stays as planned.
    viewer.press(_chain_button(ui, viewer))
    viewer.press(viewer.own_input("Approve & execute plan"))
    viewer.press(ui.chain_plan_button)
    refusals = _wait_notes(ui, viewer, 8, "Not allowed")[5:]
    assert all("only the operator may" in r for r in refusals), refusals
    assert eng.chain is chain and eng.last_execution is None
    np.testing.assert_allclose(arm.q, arm.config.home_q_rad)

    op.press(_chain_button(ui, op))
    settle(lambda: eng.chain.done == 3, timeout_s=20, what="the chain run to its end")
    settle(lambda: "every step executed" in ui.chain_md.content, what="the page's chain")
    assert ui.hand_md.content == "hand: empty"
    np.testing.assert_allclose(
        eng.scene.means[eng.mug_idx].mean(0).numpy()[:2],
        PLACE_XY,
        atol=1e-3,  # rode with the fake arm (IK within 0.2 mm)
    )
    settle(lambda: _chain_button(ui, op).disabled, what="nothing to approve")
    assert len(_notes(ui, op, "Refused")) == 3  # the bad place points only


def test_a_chain_approved_step_by_step_stops_at_a_failing_step_and_says_why(page):
    ui, eng = page
    arm = eng.source.robot
    op, viewer = ui.connect(), ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    chain = _plan_pick_place_home(ui, eng, op)
    whole = _chain_button(ui, op)  # drawn for the chain from step 1

    op.press(op.own_input(f"Approve & execute plan {chain.steps[0].plan_hash[:12]}"))
    settle(lambda: eng.chain.done == 1, timeout_s=20, what="step 1 alone")
    settle(lambda: "chain step 2/3: place plan" in ui.plan_md.content, what="step 2 shown")
    assert "holds **mug**" in ui.hand_md.content
    rest = f"Approve chain {chain.chain_hash[:12]} from step 2 & execute"
    settle(lambda: _chain_button(ui, op).label == rest, what="the rest")
    # The button drawn for the whole chain named steps 1-3: step 1 has run since.
    op.press(whole)
    note = _wait_notes(ui, op, 1, "Refused")[-1]
    assert f"chain {chain.chain_hash[:12]} is no longer the plan" in note
    assert eng.chain.done == 1

    arm.fail_next_move = True  # the place's first move stops in a reflex
    op.press(_chain_button(ui, op))
    settle(lambda: eng.chain.failed is not None, timeout_s=20, what="the failed step")
    why = "stopped at step 2 (place): reflex: cartesian reflex (test) at above-place"
    settle(lambda: why in ui.chain_md.content, what="the page's reason")
    assert "(step 3 did not run)" in ui.chain_md.content
    for client in (op, viewer):  # every page is told
        assert "chain stopped at step 2" in _wait_notes(ui, client, 1, "chain stopped")[-1]
    # The hand and the scene are what ran: the mug still held, never put down.
    assert "holds **mug**" in ui.hand_md.content and eng.state().hand["holding"] == "mug"
    assert arm.joint_moves == 0
    settle(lambda: _chain_button(ui, op).disabled, what="nothing to approve")


def test_a_stale_chain_cannot_be_approved(page):
    ui, eng = page
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    chain = _plan_pick_place_home(ui, eng, op)
    seen = _chain_button(ui, op)
    eng._scene_changed("a tracked object moved (test)")  # as tracking would, on its thread
    settle(lambda: "cannot run: the scene changed since chain" in ui.chain_md.content)
    settle(lambda: _chain_button(ui, op).disabled, what="the disabled button")
    op.press(seen)
    note = _wait_notes(ui, op, 1, "Refused")[-1]
    assert f"chain {chain.chain_hash[:12]} is no longer the plan" in note
    assert eng.chain.done == 0 and eng.last_execution is None
    # Planned again on the scene as it is now, it can be approved.
    op.press(ui.chain_plan_button)
    settle(lambda: not _chain_button(ui, op).disabled, what="a new button")
