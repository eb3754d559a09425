"""A query runs with the words the operator saw, driven over the websocket as in
test_ui_roles (no browser). viser's page sends one GUI message per 50 ms and keeps only
the latest pending one, so a press right after a keystroke can reach the server without
that keystroke; and the press's callback runs on viser's thread pool, after later messages
may have landed. The Query button names the words the server holds and is made anew when
they change (app.ui.QueryPress)."""

from __future__ import annotations

import threading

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


def test_a_press_runs_the_words_its_button_named(page, sent) -> None:  # noqa: F811
    ui, _, submitted = page
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    before = ui.query_button
    assert before.label == "Query (type an object)"
    op.update(ui.object_text, {"value": "mug"})
    # As the page sends a press within 50 ms of typing "handle": the last keystroke's
    # message was replaced by the press, the server has the part as it was before it.
    op.update(ui.part_text, {"value": "handl"})
    # The press was of the button the page drew before the typing reached the server.
    op.press(before)
    note = _wait_notes(ui, op, 1, "Query not run")[-1]
    assert "the words changed since your page drew 'Query (type an object)'" in note
    assert "(\"Query 'mug' / 'handl'\")" in note
    assert _queries(submitted) == []
    # The operator's page was sent the fields as the server holds them: it shows "handl",
    # and its one Query button says so; a press of it runs what it says.
    assert ("Object", "mug") in sent and ("Part", "handl") in sent
    assert ui.query_button.label == "Query 'mug' / 'handl'"
    assert (
        len(
            [
                h
                for h in ui.server.gui._gui_input_handle_from_uuid.values()
                if getattr(h, "label", "").startswith("Query")
            ]
        )
        == 1
    )
    op.press(ui.query_button)
    settle(lambda: _queries(submitted), what="the query")
    (asked,) = _queries(submitted)
    assert (asked["object"], asked["part"]) == ("mug", "handl")


def test_a_query_reads_the_fields_as_they_were_at_the_press(page, sent) -> None:  # noqa: F811
    ui, _, submitted = page
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    op.update(ui.object_text, {"value": "mug"})
    op.update(ui.part_text, {"value": "handle"})
    drain(ui.server, op)
    # The press's callback runs only once an edit that came after the press has landed
    # (viser runs it on its thread pool; here it waits for that edit).
    landed = threading.Event()
    button = ui.query_button
    callbacks = list(button._impl.update_cb)
    button._impl.update_cb[:] = [lambda e: (landed.wait(5.0), [cb(e) for cb in callbacks])]
    op.press(button)
    op.update(ui.part_text, {"value": "rim"})  # typed after the press
    settle(lambda: ui.part_text.value == "rim", what="the later edit")
    landed.set()
    settle(lambda: _queries(submitted), what="the query")
    (asked,) = _queries(submitted)
    assert asked["object"] == "mug" and asked["part"] == "handle", asked
    assert ("Part", "handle") in sent  # the page shows what ran
    assert ui.query_button.label == "Query 'mug' / 'rim'"  # ... and what a press runs now


def test_the_instance_is_one_of_the_fields_its_button_names(page) -> None:  # noqa: F811
    ui, _, submitted = page
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    op.update(ui.object_text, {"value": "mug"})
    op.update(ui.instance_number, {"value": 1})
    settle(lambda: ui.query_button.label == "Query 'mug' (instance 1)", what="the label")
    op.press(ui.query_button)
    settle(lambda: _queries(submitted), what="the query")
    assert _queries(submitted)[-1]["instance"] == 1
    op.update(ui.instance_number, {"value": -1})  # -1: ask when it matches several
    settle(lambda: ui.query_button.label == "Query 'mug'", what="the label")
    op.press(ui.query_button)
    settle(lambda: len(_queries(submitted)) == 2, what="the second query")
    assert _queries(submitted)[-1]["instance"] is None
