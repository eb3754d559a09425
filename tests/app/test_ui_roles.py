"""The operator page's safety promise against a client that sends what it likes.

A real viser server runs the page over a real engine (with a fake robot that must never be
asked to move); clients connect over the websocket and send viser's wire messages by hand
(tests/app/hostile_client.py): a viewer, someone who guesses the passcode, and an operator.
"""

from __future__ import annotations

import contextlib
import logging

import pytest

from app.engine import Event, PreparedPlan, VerbRefusedError
from app.passcode import UnlockLimitConfig, UnlockLimiter, generate_passcode
from app.scene_store import SceneNameError, SceneStore
from tests.app.hostile_client import HostileClient, drain, settle, shift_click
from tests.app.test_engine import _engine, _FakeRobot

PASSCODE = "correct-horse-battery"


@pytest.fixture
def page(tmp_path):
    """(ui, engine, submitted): the page with a passcode; ``submitted`` records every verb
    the page queued (execute, save and load are recorded, not run), ``ui.notes`` every note
    the page sent one client (a refusal is one: tests wait for it, not for a time)."""
    eng = _engine(robot=_FakeRobot())
    submitted: list[tuple[str, dict]] = []
    real_submit = eng.submit

    def submit(verb: str, **kwargs):
        submitted.append((verb, kwargs))
        if verb in ("execute", "save", "load"):
            return None
        return real_submit(verb, **kwargs)

    eng.submit = submit
    stops: list[int] = []
    eng.stop_robot = lambda: stops.append(1)
    with open_page(tmp_path, eng) as ui:
        ui.stops = stops
        yield ui, eng, submitted


@contextlib.contextmanager
def open_page(tmp_path, eng, history=None):
    """The operator page with a passcode over ``eng`` on a real viser server (closed with
    the engine after), keeping ``history`` (app.history.HistoryLog) if given;
    ``ui.connect()`` opens a hostile client and ``ui.notes`` records (client id, title,
    body) of each note the page sent one client."""
    from app.ui import OperatorUI, UIConfig
    from app.viewer import make_server

    server = make_server("127.0.0.1", 0)
    config = UIConfig(
        passcode=PASSCODE,
        scenes_dir=tmp_path / "scenes",
        unlock=UnlockLimitConfig(free_attempts=2, first_wait_s=30.0),
    )
    ui = OperatorUI(server, eng, config, history=history)
    notes: list[tuple[int, str, str]] = []  # (client id, title, body) of each note to a client
    notify = ui._notify
    ui._notify = lambda client, title, body, **kw: (
        notes.append((client.client_id, title, body)),
        notify(client, title, body, **kw),
    )
    ui.notes = notes
    clients: list[HostileClient] = []

    def connect() -> HostileClient:
        c = HostileClient(server)
        clients.append(c)
        settle(lambda: c.client_id in ui._approve_buttons, what="the client's panel")
        return c

    ui.connect = connect
    try:
        yield ui
    finally:
        for c in clients:
            c.close()
        ui.close()
        eng.close()
        server.stop()


def _unlock(ui, client: HostileClient, passcode: str = PASSCODE) -> str:
    """Type ``passcode`` and press Unlock; returns the page's answer (a note to the client)."""
    before = len(_notes(ui, client, "Operator"))
    client.update(client.own_input("Operator passcode"), {"value": passcode})
    client.press(client.own_input("Unlock operator controls"))
    return _wait_notes(ui, client, before + 1, "Operator")[-1]


def _notes(ui, client: HostileClient, title: str | None = None) -> list[str]:
    return [b for cid, t, b in ui.notes if cid == client.client_id and title in (None, t)]


def _wait_notes(ui, client: HostileClient, count: int, title: str | None = None) -> list[str]:
    settle(lambda: len(_notes(ui, client, title)) >= count, what=f"{count} notes")
    return _notes(ui, client, title)


def _show_plan(ui, eng, plan_hash: str) -> PreparedPlan:
    """What the engine does when it prepares a plan: set it, tell the views."""
    prepared = PreparedPlan(None, plan_hash, 0, eng.scene_version, f"plan {plan_hash}")
    eng.prepared = prepared
    ui._on_event(Event("plan", "plan_grasp", data={"prepared": prepared}))
    return prepared


def test_no_client_can_strip_the_stop_buttons_callback(page) -> None:
    ui, _, _ = page
    c = ui.connect()
    stop = ui.stop_button
    callbacks = list(stop._impl.update_cb)
    # viser 1.1.1 sets any attribute a client names; each of these would disarm the button.
    for updates in (
        {"update_cb": []},
        {"removed": True},
        {"is_button": False},
        {"sync_cb": None},
        {"value": True, "update_cb": []},
    ):
        c.update(stop, updates)
    c.upload_empty(stop)  # viser takes an upload aimed at any input
    drain(ui.server, c)
    assert stop._impl.update_cb == callbacks and not stop._impl.removed
    assert stop._impl.is_button and stop._impl.value is False
    # Stopping stays open to everyone, viewers included.
    c.press(stop)
    settle(lambda: ui.stops == [1], what="the stop")


def test_a_viewer_cannot_change_the_shared_inputs(page) -> None:
    ui, eng, submitted = page
    viewer = ui.connect()
    before = {h.label: h.value for h in (ui.object_text, ui.part_threshold, ui.grasp_choice)}
    viewer.update(ui.object_text, {"value": "screwdriver"})
    viewer.update(ui.part_threshold, {"value": 0.1})
    viewer.update(ui.grasp_choice, {"value": "(none)"})
    viewer.update(ui.track_toggle, {"value": True})
    viewer.upload_empty(ui.object_text)
    drain(ui.server, viewer)
    assert {h.label: h.value for h in (ui.object_text, ui.part_threshold, ui.grasp_choice)} == (
        before
    )
    assert ui.track_toggle.value is False and not eng.tracking
    assert len(_notes(ui, viewer, "Not allowed")) == 4 and len(_notes(ui, viewer, "Refused")) == 1
    # Every button of the shared panel but Stop is the operator's too.
    buttons = (ui.scan_button, ui.build_button, ui.query_button, ui.propose_button)
    for b in (*buttons, ui.refine_button, ui.cancel_button):
        viewer.press(b)
    refusals = _wait_notes(ui, viewer, 4 + 6, "Not allowed")[4:]
    assert all("only the operator may" in r for r in refusals), refusals
    assert submitted == [] and not eng._cancel.is_set()

    # The operator's changes land, checked as values of their input.
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    assert ui.is_operator(op.client_id) and not ui.is_operator(viewer.client_id)
    op.update(ui.object_text, {"value": "mug"})
    op.update(ui.part_threshold, {"value": 7.0})  # off the slider: refused
    op.update(ui.grasp_choice, {"value": "#3 not an option"})  # refused
    drain(ui.server, op)
    assert ui.object_text.value == "mug"
    assert ui.part_threshold.value == before["Part threshold"]
    assert ui.grasp_choice.value == "(none)"


def test_the_approval_names_the_plan_the_operator_saw(page) -> None:
    ui, eng, submitted = page
    op, viewer = ui.connect(), ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    _show_plan(ui, eng, "a" * 64)
    seen = op.own_input("Approve & execute")
    assert seen.label == f"Approve & execute plan {'a' * 12}" and not seen.disabled
    # Between the operator's look and click, the plan changes (another operator, a verb).
    _show_plan(ui, eng, "b" * 64)
    op.press(seen)  # the button the operator's page drew for plan a
    (note,) = _wait_notes(ui, op, 1, "Refused")
    assert "the plan changed since you looked: plan aaaaaaaaaaaa" in note
    assert submitted == []  # a removed button's press never reaches the engine
    # The viewer's own button runs nothing either.
    viewer.press(viewer.own_input("Approve & execute"))
    (note,) = _wait_notes(ui, viewer, 1, "Not allowed")
    assert "only the operator may" in note and submitted == []
    # The operator's current button names plan b: that approval is queued, with b's hash.
    op.press(op.own_input("Approve & execute"))
    drain(ui.server, op)
    settle(lambda: submitted == [("execute", {"plan_hash": "b" * 64})], what="the approval")


def test_the_engine_refuses_an_approval_of_another_plan() -> None:
    with _engine(robot=_FakeRobot()) as eng:
        eng.prepared = PreparedPlan(None, "b" * 64, 0, eng.scene_version, "plan b")
        with pytest.raises(VerbRefusedError, match="the plan changed since you looked"):
            eng.submit("execute", plan_hash="a" * 64)
        with pytest.raises(VerbRefusedError, match="the plan changed since you looked"):
            eng.submit("execute", plan_hash=None)
        # Approved while it was the plan, replaced before the worker got to it: refused there.
        eng.source.gate.clear()
        eng.submit("scan")  # holds the worker
        queued = eng.submit("execute", plan_hash="b" * 64)
        eng.prepared = PreparedPlan(None, "c" * 64, 0, eng.scene_version, "plan c")
        eng.source.gate.set()
        with pytest.raises(VerbRefusedError, match="the plan changed since you looked"):
            queued.result(10)
        assert eng.last_execution is None


def test_save_and_load_are_the_operators_and_stay_in_the_scenes_folder(page, tmp_path) -> None:
    ui, _, submitted = page
    viewer = ui.connect()
    viewer.update(ui.save_name, {"value": "../outside"})
    viewer.press(ui.save_button)
    viewer.press(ui.load_button)
    assert len(_wait_notes(ui, viewer, 3, "Not allowed")) == 3 and submitted == []
    assert ui.save_name.value == "scene"
    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    bad = ("../outside", "/etc", ".hidden", "a/b", "")
    for k, name in enumerate(bad):  # one at a time: a press reads the field when it runs
        op.update(ui.save_name, {"value": name})
        op.press(ui.save_button)
        assert f"scene name {name!r}" in _wait_notes(ui, op, k + 1, "Refused")[-1]
    assert submitted == []
    op.update(ui.save_name, {"value": "kitchen"})
    op.press(ui.save_button)
    settle(lambda: len(submitted) == 1)
    assert submitted[0] == ("save", {"path": str(tmp_path / "scenes" / "kitchen")})
    op.press(ui.load_button)  # nothing saved yet: "(none saved)" is no scene
    notes = _wait_notes(ui, op, len(bad) + 1, "Refused")
    assert "not a saved scene" in notes[-1] and len(submitted) == 1


def test_scene_store_names_only_its_own_folders(tmp_path) -> None:
    store = SceneStore(tmp_path / "scenes")
    assert store.names() == []
    (tmp_path / "scenes" / "kitchen").mkdir(parents=True)
    (tmp_path / "scenes" / "kitchen" / "scene.json").write_text("{}")
    (tmp_path / "scenes" / "notes").mkdir()  # no scene.json: not a scene
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "scene.json").write_text("{}")
    (tmp_path / "scenes" / "link").symlink_to(tmp_path / "elsewhere")
    assert store.names() == ["kitchen"]
    assert store.path_for_load("kitchen") == tmp_path / "scenes" / "kitchen"
    for bad in ("link", "notes", "../elsewhere", str(tmp_path / "elsewhere")):
        with pytest.raises(SceneNameError, match="not a saved scene"):
            store.path_for_load(bad)
    for bad in ("../x", "a/b", ".x", "", "x" * 65, "link"):
        with pytest.raises(SceneNameError):
            store.path_for_save(bad)
    assert store.path_for_save(" new-scene_1.v2 ") == tmp_path / "scenes" / "new-scene_1.v2"


def test_wrong_passcodes_back_off_per_address_and_are_logged(page, caplog) -> None:
    ui, _, _ = page
    guesser = ui.connect()
    with caplog.at_level(logging.WARNING, logger="app.ui"):
        for guess in ("000000", "123456", "654321"):
            assert "wrong passcode" in _unlock(ui, guesser, guess)
    assert not ui.is_operator(guesser.client_id)
    failures = [r.getMessage() for r in caplog.records if "wrong operator passcode" in r.msg]
    assert len(failures) == 3 and all("127.0.0.1" in m for m in failures), failures
    assert "next try in 30 s" in failures[-1]
    assert "wait 30 s" in _notes(ui, guesser, "Operator")[-1]
    # Waiting now: even the right passcode is not looked at, from a new connection too.
    again = ui.connect()
    note = _unlock(ui, again)
    assert "too many wrong passcodes" in note and not ui.is_operator(again.client_id)
    assert ui._limiter.failures("127.0.0.1") == 3


def test_unlock_limiter_waits_grow_and_a_success_clears_them() -> None:
    now = [0.0]
    lim = UnlockLimiter(UnlockLimitConfig(free_attempts=3, first_wait_s=2.0), clock=lambda: now[0])
    assert [lim.failed("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert lim.failed("a") == 2.0 and lim.wait_s("a") == 2.0 and lim.wait_s("b") == 0.0
    now[0] += 2.0
    assert lim.wait_s("a") == 0.0 and lim.failed("a") == 4.0
    now[0] += 4.0
    waits = [lim.failed("a") for _ in range(12)]
    assert waits[0] == 8.0 and waits[-1] == 600.0  # capped
    lim.succeeded("a")
    assert lim.wait_s("a") == 0.0 and lim.failures("a") == 0


def test_generated_passcodes_have_80_random_bits() -> None:
    codes = {generate_passcode() for _ in range(50)}
    assert len(codes) == 50
    for code in codes:
        assert len(code.replace("-", "")) == 16  # 16 base32 characters = 80 bits


def test_a_second_operator_is_told_who_holds_the_controls_and_since_when(page) -> None:
    ui, _, submitted = page
    first, second = ui.connect(), ui.connect()
    assert _unlock(ui, first) == "operator controls unlocked"
    note = _unlock(ui, second)
    assert note.startswith(f"operator controls are held by client {first.client_id} at ")
    assert "since " in note and " ago)" in note
    assert ui.is_operator(first.client_id) and not ui.is_operator(second.client_id)
    # The second page's presses are a viewer's.
    before = len(_notes(ui, second, "Not allowed"))
    second.press(ui.scan_button)
    assert "only the operator may" in _wait_notes(ui, second, before + 1, "Not allowed")[-1]
    assert not any(verb == "scan" for verb, _ in submitted)
    # Released, the controls go to the next client that unlocks.
    first.press(first.own_input("Release operator controls"))
    assert _wait_notes(ui, first, 2, "Operator")[-1] == "operator controls released"
    assert not ui.is_operator(first.client_id)
    assert _unlock(ui, second) == "operator controls unlocked"
    # Leaving frees them too.
    second.close()
    settle(lambda: ui._command.holder is None, what="the controls freed by the leaving page")
    assert _unlock(ui, first) == "operator controls unlocked"


def test_the_command_lock_has_one_holder() -> None:
    from app.command_lock import CommandLock

    t = [1000.0]
    lock = CommandLock(clock=lambda: t[0])
    assert lock.acquire(1, "10.0.0.1").client_id == 1
    t[0] += 90.0
    held = lock.acquire(2, "10.0.0.2")
    assert (held.client_id, held.address, held.since) == (1, "10.0.0.1", 1000.0)
    assert held.describe(now=t[0]).endswith("(90 s ago)")
    assert not lock.release(2) and lock.holds(1)
    assert lock.release(1) and lock.holder is None
    assert lock.acquire(2, "10.0.0.2").client_id == 2


def test_the_next_steps_are_the_operators_and_name_what_was_asked(page) -> None:
    from app.ui import table_point

    ui, _, submitted = page
    viewer, op = ui.connect(), ui.connect()
    buttons = (ui.place_button, ui.put_back_button, ui.release_button, ui.home_button)
    for b in (*buttons, ui.open_drawer_button, ui.close_drawer_button, ui.place_on_button):
        viewer.press(b)
    refusals = _wait_notes(ui, viewer, 7, "Not allowed")
    assert all("only the operator may" in r for r in refusals), refusals
    shift_click(viewer, (0.4, 0.1, 1.0), (0.0, 0.0, -1.0))  # a viewer's place point: refused
    assert "only the operator may" in _wait_notes(ui, viewer, 8, "Not allowed")[-1]
    assert tuple(ui.place_xy.value) == (0.5, 0.0) and submitted == []

    assert _unlock(ui, op) == "operator controls unlocked"
    height = ui.engine.table.height_m if ui.engine.table is not None else 0.0
    # Shift+click on the table sets the place point where the ray meets the table top.
    shift_click(op, (0.30, 0.20, height + 1.0), (0.1, -0.2, -1.0))
    settle(lambda: tuple(ui.place_xy.value) == (0.4, 0.0), what="the clicked place point")
    op.press(ui.place_button)
    settle(lambda: any(v == "plan_place" for v, _ in submitted), what="the place verb")
    assert ("plan_place", {"x_m": 0.4, "y_m": 0.0, "yaw_deg": None}) in submitted
    op.update(ui.place_keep_yaw, {"value": False})
    op.update(ui.place_yaw, {"value": 45.0})
    op.update(ui.drawer_m, {"value": 0.1})
    drain(ui.server, op)
    for b in (ui.place_button, ui.open_drawer_button, ui.home_button):
        op.press(b)
    settle(lambda: len(submitted) >= 4, what="three more verbs")
    assert submitted[1:4] == [
        ("plan_place", {"x_m": 0.4, "y_m": 0.0, "yaw_deg": 45.0}),
        ("plan_open_drawer", {"distance_m": 0.1}),
        ("plan_home", {}),
    ]
    op.press(ui.place_on_button)  # nothing typed: refused on the page, nothing submitted
    settle(
        lambda: any("type what to put it on" in n for n in _notes(ui, op, "Refused")),
        what="the refusal of an empty place-on text",
    )
    op.update(ui.place_on_text, {"value": " pan "})
    drain(ui.server, op)
    op.press(ui.place_on_button)
    settle(lambda: len(submitted) >= 5, what="the place-on verb")
    assert submitted[4] == ("plan_place_on", {"text": "pan", "yaw_deg": 45.0})
    # The ray meets the table top in front of the camera only.
    assert table_point((0, 0, 1), (0, 0, 1), 0.0) is None
    assert table_point((0, 0, 1), (1, 0, 0), 0.0) is None
    assert table_point((0, 0, 1), (0.5, 0, -1), 0.2) == (0.4, 0.0)


def test_a_page_that_leaves_mid_motion_lets_it_finish_and_the_next_page_sees_it(page) -> None:
    """The operator's browser goes away while the arm moves: the motion runs to its end (the
    engine's worker owns it, not the page), the controls are freed, and a page that opens
    afterwards shows the execution's true result and no plan to approve."""
    import threading

    import numpy as np

    from app.engine import PreparedPlan
    from robot_io.execute import ExecutionResult
    from robot_io.plans import grasp_plan

    ui, eng, _ = page
    del eng.submit  # the fixture records execute; here it runs (on a slow fake executor)
    moving, finish = threading.Event(), threading.Event()

    class SlowExecutor:
        def execute(self, plan, token, on_step=None):
            moving.set()
            assert finish.wait(30), "the test never let the motion finish"
            return ExecutionResult(
                True, plan.kind, plan.target, token, len(plan.steps), lift_m=0.08, held_s=3.0
            )

    eng._executor_for = lambda robot: SlowExecutor()
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 0.1)
    plan = grasp_plan(T, 0.03, np.eye(4), target="mug")
    prepared = PreparedPlan(plan, plan.content_hash(), 0, eng.scene_version, plan.describe())
    eng.prepared = prepared
    ui._on_event(Event("plan", "plan_grasp", data={"prepared": prepared}))

    op = ui.connect()
    assert _unlock(ui, op) == "operator controls unlocked"
    op.press(op.own_input(f"Approve & execute plan {prepared.plan_hash[:12]}"))
    assert moving.wait(10), "the approved plan never started"
    op.close()  # the page leaves mid-motion
    settle(lambda: ui._command.holder is None, what="the controls freed")
    assert eng.state().executing and eng.last_execution is None
    finish.set()
    settle(lambda: eng.last_execution is not None and not eng.state().executing, what="the end")
    settle(lambda: "execution: **success**" in ui.execution_md.content, what="the page's result")
    late = ui.connect()
    assert ui._approve_buttons[late.client_id][1] is None  # nothing left to approve
    assert "execution: **success**" in ui.execution_md.content
