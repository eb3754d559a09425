"""The history log: lines written whole by many threads, read back as data (a bad line is an
error naming the file and the line), and the engine's verbs turned into lines on the fake
arm of test_engine_chains (a grasp planned, approved and executed)."""

from __future__ import annotations

import json
import threading
from datetime import datetime

import pytest

from app.engine import VerbRefusedError
from app.history import (
    HISTORY_NAME,
    EventHistory,
    HistoryError,
    HistoryLog,
    RefusalBudget,
    entry_words,
    history_table,
    read_history,
)
from tests.app.test_engine_chains import chain_engine


def test_lines_are_appended_whole_and_read_back(tmp_path) -> None:
    path = tmp_path / HISTORY_NAME
    path.write_text(
        json.dumps({"time": "t0", "role": "viewer", "what": "stop", "verb": "x", "result": "done"})
        + "\n"
    )  # a log is appended to, never truncated
    with HistoryLog(path, clock=lambda: 1_700_000_000.25) as log:
        e = log.record("query", "done", reason="selected 3", object="mug", object_count=3)
    assert datetime.fromisoformat(e["time"]).timestamp() == e["epoch"] == 1_700_000_000.25
    assert (e["role"], e["what"], e["plan_hash"], e["object"]) == ("operator", "query", None, "mug")
    lines = read_history(tmp_path)  # the run folder, or the file itself
    assert lines == read_history(path) and len(lines) == 2 and lines[1] == e
    with pytest.raises(ValueError, match="role 'admin' is not one of"):
        HistoryLog(tmp_path / "other.jsonl").record("scan", "done", role="admin")


def test_concurrent_appends_never_interleave(tmp_path) -> None:
    log = HistoryLog(tmp_path / HISTORY_NAME, keep=10)
    reason = "x" * 300  # several lines per pipe buffer: a torn write would split one

    def writer(k: int) -> None:
        for i in range(50):
            log.record("scan", "done", reason=reason, writer=k, i=i)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    log.close()
    lines = read_history(log.path)
    assert len(lines) == 400 and len(log.recent()) == 10
    for k in range(8):  # each writer's lines, whole and in its order
        assert [e["i"] for e in lines if e["writer"] == k] == list(range(50))
    with pytest.raises(ValueError, match="is closed"):
        log.record("scan", "done")


@pytest.mark.parametrize(
    ("text", "why"),
    [
        (b'{"time": "t", "role": "operator", "what": "scan", "verb": "scan"', "not JSON"),
        (b"[1, 2]", "a JSON list, not an object"),
        (b'{"time": "t", "role": "root", "what": "scan", "verb": "s", "result": "done"}', "role"),
        (b'{"time": "t", "role": "viewer", "what": "scan", "verb": "scan"}', "'result' is missing"),
        (b"\xff\xfe", "not UTF-8"),
        (b"[" * 100_000, "nested too deeply"),
    ],
)
def test_a_bad_line_is_an_error_naming_the_file_and_line(tmp_path, text, why) -> None:
    path = tmp_path / HISTORY_NAME
    with HistoryLog(path) as log:
        log.record("scan", "done")
    with path.open("ab") as f:
        f.write(b"\n" + text + b"\n")  # line 3 (line 2 is empty, skipped)
    with pytest.raises(HistoryError, match=why) as e:
        read_history(path)
    assert str(e.value).startswith(f"{path}, line 3: ")


def test_a_last_line_cut_off_is_named_so(tmp_path) -> None:
    path = tmp_path / HISTORY_NAME
    with HistoryLog(path) as log:
        log.record("scan", "done")
        log.record("build", "done")
    path.write_bytes(path.read_bytes()[:-10])  # the app stopped while it wrote line 2
    with pytest.raises(HistoryError, match=r"line 2: cut off mid-line"):
        read_history(path)


def test_a_missing_log_is_named(tmp_path) -> None:
    with pytest.raises(HistoryError, match=f"{tmp_path}: no {HISTORY_NAME} in this folder"):
        read_history(tmp_path)
    with pytest.raises(HistoryError, match="no such folder or file"):
        read_history(tmp_path / "nowhere")


def test_an_approved_and_executed_grasp_is_in_the_history(tmp_path) -> None:
    log = HistoryLog(tmp_path / HISTORY_NAME)
    eng = chain_engine()
    eng.add_listener(EventHistory(log))
    try:
        with pytest.raises(VerbRefusedError, match="no proposal 4"):
            eng.submit("select_proposal", index=4).result()
        prepared = eng.plan_grasp(0)
        result = eng.execute(prepared.plan_hash)
        assert result.ok, result.reason
        with pytest.raises(VerbRefusedError, match="no plan is prepared"):
            eng.execute(prepared.plan_hash)  # again: refused on the worker, before any motion
    finally:
        eng.close()
        log.close()
    h = prepared.plan_hash
    lines = read_history(log.path)
    got = [(e["what"], e["verb"], e["result"], e["plan_hash"]) for e in lines]
    assert got == [
        ("object proposals", "select_proposal", "refused", None),
        ("plan", "plan_grasp", "done", h),
        ("approval", "execute", "done", h),
        ("execution", "execute", "done", h),
        ("approval", "execute", "refused", None),
    ]
    assert {e["role"] for e in lines} == {"operator"}
    refusal, plan, approval, execution, again = lines
    assert again["reason"].startswith("no plan is prepared")
    assert refusal["reason"] == "no proposal 4; propose objects first"
    assert plan["goal"] == approval["goal"] == "pick the mug" and plan["kind"] == "grasp"
    assert plan["reason"] == "planned: pick the mug"
    assert approval["reason"] == "approved pick the mug"
    assert execution["kind"] == "grasp" and execution["reason"] == "executed the grasp plan"
    assert entry_words(approval) == (
        f"`{approval['time'][11:19]}` operator · **approval** done · plan `{h[:12]}` · "
        "approved pick the mug"
    )
    table = history_table(lines).splitlines()
    assert table[0].split() == ["time", "role", "what", "result", "plan", "reason"]
    assert h[:12] in table[3] and table[3].endswith("approved pick the mug")


def test_a_client_refused_over_and_over_gets_a_few_lines_a_minute() -> None:
    t = [0.0]
    budget = RefusalBudget(lines=3, window_s=60.0, clock=lambda: t[0])
    assert [budget.take("viewer") for _ in range(5)] == [(True, 0)] * 3 + [(False, 0)] * 2
    assert budget.take("other") == (True, 0)  # each client has its own
    t[0] = 60.0
    assert budget.take("viewer") == (True, 2)  # the next line counts the two left out
    assert budget.take("viewer") == (True, 0)


def test_each_end_of_a_verb_is_one_line(tmp_path) -> None:
    """Events as the engine sends them: a cancelled build, a failure that is not a refusal,
    a chain's end under its hash, tracking's end; progress and the running verb's own
    events make no line of their own."""
    from types import SimpleNamespace

    from app.engine import Event

    log = HistoryLog(tmp_path / HISTORY_NAME)
    listen = EventHistory(log)
    chain = SimpleNamespace(chain_hash="c" * 64, steps=(SimpleNamespace(plan=None),) * 2)
    for ev in (
        Event("started", "build"),
        Event("progress", "build", "optimise 3/10", {"stage": "optimise", "done": 3, "total": 10}),
        Event("cancelled", "build", "build cancelled"),
        Event("started", "scan"),
        Event("failed", "scan", "scan failed: OSError: the camera is gone", {"error": "OSError"}),
        Event("started", "execute_chain"),
        Event("chain", "execute", "chain step 2/2 done", {"chain": chain}),
        Event("finished", "execute_chain", f"chain {'c' * 12}: every step executed"),
        Event("track", None, "ok", {"info": {"status": "ok"}}),
        Event("track", None, "tracking stopped", {"info": {"status": "stopped", "object": "mug"}}),
    ):
        listen(ev)
    log.close()
    got = [(e["what"], e["result"], e["reason"], e["plan_hash"]) for e in read_history(log.path)]
    assert got == [
        ("build", "cancelled", "cancelled by the operator", None),
        ("scan", "failed", "the camera is gone", None),
        ("execution", "done", f"chain {'c' * 12}: every step executed", "c" * 64),
        ("track", "done", "tracking stopped", None),
    ]
