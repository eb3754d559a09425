"""The status line and the plan panel in the operator's words, on the page of
test_ui_overlays (the fake arm, the mug selected, one grasp proposed), pressed over the
websocket as in test_ui_roles."""

from __future__ import annotations

from tests.app.hostile_client import settle
from tests.app.test_ui_overlays import page  # noqa: F401  (the fixture)
from tests.app.test_ui_roles import _unlock, _wait_notes


def test_the_status_says_what_happened_in_the_operators_words(page) -> None:  # noqa: F811
    ui, eng = page
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"

    # A refusal on the worker names no exception class and no verb identifier.
    eng.submit("select_proposal", index=4)
    settle(lambda: "failed" in ui.status.text, what="the failure")
    assert ui.status.text == "Choosing a proposal failed: no proposal 4; propose objects first"

    prepared = eng.plan_grasp(0)
    settle(lambda: "Plan ready" in ui.plan_md.content, what="the plan")
    # Goal, steps and duration from the plan; the steps wrap (no code block to cut them).
    assert ui.plan_md.content.startswith("**Plan ready: pick the mug, 7 steps, about ")
    assert f"approve plan `{prepared.plan_hash[:12]}` (grasp #0)" in ui.plan_md.content
    assert "```" not in ui.plan_md.content
    assert ui.status.text.endswith(": check it, then approve")

    op.press(ui.stop_button)
    note = _wait_notes(ui, op, 1, "Stop robot")[-1]
    assert note == (
        "Stop robot pressed by the operator: no motion was running; the robot stays still"
    )

    op.update(ui.save_name, {"value": "demo"})
    op.press(ui.save_button)
    settle(lambda: ui.status.text.startswith("Saved the scene to"), what="the save")
    assert ui.status.text == f"Saved the scene to {ui.store.root / 'demo'}"
