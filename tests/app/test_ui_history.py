"""The History panel and the run's log on the page, pressed over the websocket as in
test_ui_roles, on the fake arm of test_engine_chains (the mug selected, one grasp
proposed): a viewer's refused presses are in the log as the viewer's, the operator's
approval and its motion with the plan's hash, and Export run saves the scene beside the
log."""

from __future__ import annotations

import pytest

from app.history import HISTORY_NAME, EventHistory, HistoryLog, entry_words, read_history
from tests.app.hostile_client import drain, settle
from tests.app.test_engine_chains import chain_engine
from tests.app.test_ui_roles import _unlock, _wait_notes, open_page


@pytest.fixture
def page(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    log = HistoryLog(run / HISTORY_NAME)
    eng = chain_engine()
    eng.add_listener(EventHistory(log))
    with open_page(tmp_path, eng, history=log) as ui:
        yield ui, eng, log
    log.close()


def _lines(log, **match) -> list[dict]:
    return [e for e in read_history(log.path) if all(e.get(k) == v for k, v in match.items())]


def test_the_history_shows_who_was_refused_and_what_was_approved(page) -> None:
    ui, eng, log = page
    run = log.path.parent
    assert ui.history_md.content == f"history of this run ({run}): nothing yet"
    viewer = ui.connect()
    viewer.press(ui.scan_button)
    viewer.update(ui.object_text, {"value": "screwdriver"})
    viewer.press(ui.export_button)
    _wait_notes(ui, viewer, 3, "Not allowed")
    # A press runs on viser's thread pool, a refused update on its event loop: any order.
    refused = {e["what"]: e for e in _lines(log, role="viewer", result="refused")}
    assert sorted((e["what"], e["verb"]) for e in refused.values()) == [
        ("input", "change_input"),
        ("save", "save"),  # Export run saves the scene
        ("scan", "scan"),
    ]
    assert refused["scan"]["reason"] == (
        "only the operator may do this; unlock operator controls with the passcode"
    )
    assert refused["input"]["reason"].startswith(
        "'Object': only the operator may change the shared controls"
    )

    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    op.press(op.own_input("Approve & execute"))  # no plan yet: its button is disabled
    _wait_notes(ui, op, 1, "Refused")
    (no_plan,) = _lines(log, what="approval", result="refused")
    assert (no_plan["role"], no_plan["reason"]) == ("operator", "no plan to approve: pick a grasp")
    prepared = eng.plan_grasp(0)
    approve = op.own_input("Approve & execute")  # drawn by the plan's event, before it returned
    assert approve.label.endswith(prepared.plan_hash[:12]) and not approve.disabled
    op.press(approve)
    drain(ui.server, op)
    settle(lambda: _lines(log, what="execution"), what="the execution's line")
    h = prepared.plan_hash
    (approval,) = _lines(log, what="approval", result="done")
    assert (approval["role"], approval["result"], approval["plan_hash"]) == ("operator", "done", h)
    (execution,) = _lines(log, what="execution")
    assert (execution["result"], execution["plan_hash"]) == ("done", h)
    # The panel: newest first, the approval as the log has it.
    settle(lambda: entry_words(execution) in ui.history_md.content, what="the panel")
    head, *shown = ui.history_md.content.split("\n\n")
    assert head == (
        f"history of this run ({run}): the last {len(shown)} of {log.count}; "
        f"`graspsplats log {run}` prints them all"
    )
    assert shown[:3] == [entry_words(e) for e in (execution, approval, _lines(log, what="plan")[0])]
    assert shown[1] == (
        f"`{approval['time'][11:19]}` operator · **approval** done · plan `{h[:12]}` · "
        "approved pick the mug"
    )
    assert shown[-1] == entry_words(read_history(log.path)[0])  # the oldest shown last

    viewer.press(ui.stop_button)  # open to everyone: done, as the viewer's
    _wait_notes(ui, viewer, 1, "Stop robot")
    (stop,) = _lines(log, what="stop")
    assert (stop["role"], stop["result"]) == ("viewer", "done")
    assert stop["reason"].startswith("Stop robot pressed by a viewer")

    # Export run: the scene is saved in the run's folder, beside the log.
    op.press(ui.export_button)
    settle(lambda: _lines(log, what="save", result="done"), what="the export's save")
    (save,) = _lines(log, what="save", result="done")
    assert save["result"] == "done" and save["role"] == "operator"
    assert save["reason"] == f"saved the scene to {log.path.parent / 'scene'}"
    assert (log.path.parent / "scene" / "scene.json").is_file()
    assert ui.status.text == f"Saved the scene to {log.path.parent / 'scene'}"
