"""A query runs with what the operator typed, driven over the websocket as in test_ui_roles
(no browser): viser's page sends one GUI message per 50 ms and keeps only the latest
pending one, so a press right after a keystroke can reach the server without it, and the
press's callback runs on viser's thread pool, after later messages may have landed."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest

import app.ui
from tests.app.hostile_client import drain, settle
from tests.app.test_ui_roles import _unlock, _wait_notes, page  # noqa: F401  (the fixture)


def _queries(submitted) -> list[dict]:
    return [kw for verb, kw in submitted if verb == "query"]


@pytest.fixture
def sent(monkeypatch):
    """(label, value) of every field value the page sent one client."""
    out: list[tuple[str, object]] = []
    real = app.ui.send_value

    def record(client, handle, *value):
        out.append((handle.label, value[0] if value else handle.value))
        real(client, handle, *value)

    monkeypatch.setattr(app.ui, "send_value", record)
    return out


def test_a_press_that_follows_a_keystroke_too_soon_is_not_run(page, sent) -> None:  # noqa: F811
    ui, _, submitted = page
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    op.update(ui.object_text, {"value": "mug"})
    # As the page sends a press within 50 ms of typing "handle": the last keystroke's
    # message was replaced by the press, the server has the part as it was before it.
    op.update(ui.part_text, {"value": "handl"})
    op.press(ui.query_button)
    note = _wait_notes(ui, op, 1, "Query not run")[-1]
    assert "Object 'mug', Part 'handl'" in note and "press Query again" in note
    assert _queries(submitted) == []
    # The operator's page was sent the fields as the server holds them: it shows "handl".
    assert ("Object", "mug") in sent and ("Part", "handl") in sent


def test_a_query_reads_the_fields_as_they_were_at_the_press(page, sent) -> None:  # noqa: F811
    ui, _, submitted = page
    ui.config = replace(ui.config, query_settle_s=0.05)
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    op.update(ui.object_text, {"value": "mug"})
    op.update(ui.part_text, {"value": "handle"})
    drain(ui.server, op)
    time.sleep(0.1)  # ... and the operator moves to the button (drain's marker is a message)
    # The press's callback runs only once an edit that came after the press has landed
    # (viser runs it on its thread pool; here it waits for that edit).
    landed = threading.Event()
    callbacks = list(ui.query_button._impl.update_cb)
    ui.query_button._impl.update_cb[:] = [lambda e: (landed.wait(5.0), [cb(e) for cb in callbacks])]
    op.press(ui.query_button)
    op.update(ui.part_text, {"value": "rim"})  # typed after the press
    settle(lambda: ui.part_text.value == "rim", what="the later edit")
    landed.set()
    settle(lambda: _queries(submitted), what="the query")
    (asked,) = _queries(submitted)
    assert asked["object"] == "mug" and asked["part"] == "handle", asked
    assert ("Part", "handle") in sent  # the page shows what ran
