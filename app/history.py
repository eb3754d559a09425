"""The app's history: every verb that changes the scene or moves the robot, one JSON object
per line of ``history.jsonl`` in the run's folder (``graspsplats serve --runs-dir``).

A line (:meth:`HistoryLog.record`) holds ``time`` (ISO 8601, local time with its UTC
offset), ``epoch`` [s], ``role`` (operator or viewer), ``what`` (scan, build, query,
object proposals, grasp proposals, plan, approval, execution, stop, track, re-optimise,
save, load, move; a refusal keeps its verb's), ``verb`` (the engine's), ``result``
(:data:`RESULTS`), ``reason``, ``plan_hash`` (null where there is none; a chain's hash for
a chain) and a few short extras (the query's words, counts, the plan's goal).

:class:`EventHistory` turns the engine's events into lines (all of them the operator's:
only the operator's page and the command line submit verbs); the page records the refusals
it makes itself (a viewer's press, a refused submit) and Stop robot, with the client's role.
:func:`read_history` reads a log back as data: any bad line is an error naming the file and
the line (the log is a record; one that cannot be read whole is not silently shortened).
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import Any

HISTORY_NAME = "history.jsonl"
ROLES = ("operator", "viewer")
RESULTS = ("done", "failed", "refused", "cancelled")
MAX_HISTORY_BYTES = 64 * 2**20  # a log larger than this is refused by the reader
MAX_REASON_CHARS = 400  # a reason is cut to this (the panel and the table stay readable)
_REFUSALS = ("VerbRefusedError", "ApprovalError", "PlanRefusedError")

# What each engine verb is, as the history names it.
WHAT = {
    "scan": "scan",
    "build": "build",
    "query": "query",
    "propose_objects": "object proposals",
    "select_proposal": "object proposals",
    "propose_grasps": "grasp proposals",
    "plan_chain": "plan",
    "adopt_plan": "plan",
    "execute": "execution",
    "execute_chain": "execution",
    "track_start": "track",
    "refine": "re-optimise",
    "save": "save",
    "load": "load",
    "move_object": "move",
}


def what_of(verb: str) -> str:
    """The history's name for an engine verb ("plan" for every plan_* verb)."""
    return "plan" if verb.startswith("plan_") else WHAT.get(verb, verb)


class HistoryError(ValueError):
    """A history log that cannot be read; the message names the file (and the line)."""


class HistoryLog:
    """Appends lines to ``path`` (created if absent, never truncated) and keeps the last
    ``keep`` in memory for the page. Thread-safe: each line is one ``write`` on an
    ``O_APPEND`` descriptor, so lines never interleave, and nothing is buffered."""

    def __init__(
        self, path: str | os.PathLike[str], keep: int = 200, clock: Callable[[], float] = time.time
    ):
        self.path = Path(path)
        self._clock = clock
        self._lock = threading.Lock()
        self._recent: deque[dict] = deque(maxlen=keep)
        self.count = 0  # lines this log wrote
        self._listeners: list[Callable[[dict], None]] = []
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def add_listener(self, fn: Callable[[dict], None]) -> None:
        """``fn(entry)`` after each line is written (on the recording thread)."""
        self._listeners.append(fn)

    def record(
        self,
        verb: str,
        result: str,
        *,
        role: str = "operator",
        what: str | None = None,
        reason: str = "",
        plan_hash: str | None = None,
        **extras: Any,
    ) -> dict:
        """Append one line; returns it as written. ``extras`` must be JSON values."""
        if role not in ROLES:
            raise ValueError(f"history: role {role!r} is not one of {ROLES}")
        if result not in RESULTS:
            raise ValueError(f"history: result {result!r} is not one of {RESULTS}")
        t = float(self._clock())
        reason = " ".join(str(reason).split())
        entry = {
            "time": datetime.fromtimestamp(t).astimezone().isoformat(timespec="milliseconds"),
            "epoch": round(t, 3),
            "role": role,
            "what": what or what_of(verb),
            "verb": verb,
            "result": result,
            "reason": reason[:MAX_REASON_CHARS],
            "plan_hash": plan_hash,
            **extras,
        }
        data = (json.dumps(entry, ensure_ascii=False, allow_nan=False) + "\n").encode()
        with self._lock:
            if self._fd is None:
                raise ValueError(f"history: {self.path} is closed")
            view = memoryview(data)
            while view:  # a regular file takes it in one write; a short one is finished
                view = view[os.write(self._fd, view) :]
            self._recent.append(entry)
            self.count += 1
        for fn in list(self._listeners):
            fn(entry)
        return entry

    def recent(self, n: int | None = None) -> list[dict]:
        """The last ``n`` lines recorded by this log (all it keeps for None), oldest first."""
        with self._lock:
            out = list(self._recent)
        return out if n is None else out[-n:] if n > 0 else []

    def close(self) -> None:
        with self._lock:
            fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> HistoryLog:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class RefusalBudget:
    """How many refusals of one client the log takes: ``lines`` per ``window_s``, so that a
    page sending refused messages in a loop cannot fill the disk; the next line a client
    gets says how many were left out."""

    def __init__(
        self, lines: int = 30, window_s: float = 60.0, clock: Callable[[], float] = time.monotonic
    ):
        self.lines, self.window_s, self._clock = lines, window_s, clock
        self._lock = threading.Lock()
        self._seen: dict[Any, tuple[float, int, int]] = {}  # key -> (window start, taken, left out)

    def take(self, key: Any) -> tuple[bool, int]:
        """(whether ``key``'s refusal goes in the log now, how many before it were left out)."""
        now = self._clock()
        with self._lock:
            start, taken, left_out = self._seen.get(key, (now, 0, 0))
            if now - start >= self.window_s:
                start, taken = now, 0
            if taken >= self.lines:
                self._seen[key] = (start, taken, left_out + 1)
                return False, 0
            self._seen[key] = (start, taken + 1, 0)
            while len(self._seen) > 1024:  # clients that left
                self._seen.pop(next(iter(self._seen)))
            return True, left_out


class EventHistory:
    """An engine listener (:meth:`app.engine.Engine.add_listener`) that writes a line for
    each verb that ends (not for progress), each approval and each motion. Events come on
    the one worker thread in order (tracking's end on the tracker's), so what a verb
    reported while it ran (its plan's hash, the query's words) joins its last line."""

    def __init__(self, log: HistoryLog):
        self.log = log
        self._extras: dict[str, Any] = {}  # what the running verb reported so far

    def __call__(self, ev: Any) -> None:  # app.engine.Event
        kind, verb, data = ev.kind, ev.verb or "", ev.data
        if kind == "started":
            self._extras = {}
        elif kind == "plan" and verb != "plan_chain":
            p = data["prepared"]
            self._extras = {"plan_hash": p.plan_hash, "kind": _kind(p), "goal": _goal(p)}
        elif kind == "chain" and data.get("chain") is not None:  # planned, or a step ran
            ch = data["chain"]
            self._extras = {"plan_hash": ch.chain_hash}
            if verb == "plan_chain":
                self._extras["steps"] = [_kind(s) for s in ch.steps]
        elif kind == "selection" and verb in ("query", "select_proposal"):
            r = data.get("result")
            if r is not None:
                s = r.summary()
                keys = ("object", "part", "object_count", "part_count")
                self._extras = {k: s[k] for k in keys if s.get(k) not in (None, "")}
        elif kind == "grasps" and verb == "propose_grasps" and data.get("result") is not None:
            self._extras = {"count": len(data["result"].grasps)}
        elif kind == "scene" and verb == "load":
            self._extras = {"loaded": ev.message}
        elif kind == "proposals":
            self._extras = {"count": len(data.get("proposals") or [])}
        elif kind == "approved":
            p = data.get("prepared")
            extras = {} if p is None else {"kind": _kind(p), "goal": _goal(p)}
            if data.get("chain_hash"):
                extras["chain_hash"] = data["chain_hash"]
            self.log.record(
                "execute",
                "done",
                what="approval",
                reason=f"approved {extras.get('goal') or 'the plan'}",
                plan_hash=data.get("plan_hash"),
                **extras,
            )
        elif kind == "executed":
            r = data["result"]
            done = f"executed the {r.kind} plan"
            if r.ok and r.kind == "grasp" and r.lift_m is not None:
                done = f"lifted the object {r.lift_m:.3f} m and held it {r.held_s:.1f} s"
            self.log.record(
                "execute",
                "done" if r.ok else "failed",
                reason=r.reason or done,
                plan_hash=data.get("plan_hash"),
                kind=r.kind,
                target=r.target,
                **({"failed_step": r.failed_step} if r.failed_step else {}),
            )
        elif kind == "track" and ev.message == "tracking stopped":  # its loop's last event
            info = data.get("info") or {}
            self.log.record(
                "track_stop",
                "failed" if info.get("status") == "error" else "done",
                what="track",
                reason=info.get("reason") or ev.message,
                object=info.get("object"),
            )
        elif kind in ("finished", "failed", "cancelled") and verb:
            self._verb_ended(kind, verb, ev, data)

    def _verb_ended(self, kind: str, verb: str, ev: Any, data: dict) -> None:
        from app.operator_words import reason_words

        extras, self._extras = self._extras, {}
        if kind == "finished" and verb == "execute":
            return  # its "executed" line says how the motion ended
        if kind == "finished":
            result, reason = "done", _planned(extras) or extras.pop("loaded", ev.message)
        elif kind == "cancelled":
            result, reason = "cancelled", "cancelled by the operator"
        else:
            result = "refused" if data.get("error") in _REFUSALS else "failed"
            reason = reason_words(verb, ev.message)
        if result == "refused" and verb in ("execute", "execute_chain"):
            extras["what"] = "approval"  # refused before any motion: the approval was
        plan_hash = extras.pop("plan_hash", None)
        what = extras.pop("what", None)
        self.log.record(verb, result, what=what, reason=reason, plan_hash=plan_hash, **extras)


def _planned(extras: dict) -> str | None:
    """A plan's line: what it does ("planned: pick the mug by its handle")."""
    if extras.get("goal"):
        return f"planned: {extras['goal']}"
    if extras.get("steps"):
        return f"planned a chain of {len(extras['steps'])}: " + ", ".join(extras["steps"])
    return None


def _kind(prepared: Any) -> str:
    plan = getattr(prepared, "plan", None)
    return "plan" if plan is None else str(plan.kind)


def _goal(prepared: Any) -> str:
    from app.operator_words import plan_goal

    plan = getattr(prepared, "plan", None)
    return str(prepared.description) if plan is None else plan_goal(plan)


def new_run_folder(runs_dir: str | os.PathLike[str], now: float | None = None) -> Path:
    """A new, empty folder ``<runs_dir>/<YYYYmmdd-HHMMSS>`` (local time; ``-2``, ``-3``, ...
    after a run started in the same second) for one run of the app. ``runs_dir`` is
    created when absent; no folder that exists is ever reused."""
    root = Path(runs_dir)
    if root.exists() and not root.is_dir():
        raise ValueError(f"--runs-dir {root}: not a folder")
    root.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(time.time() if now is None else now))
    for k in range(1, 100):
        folder = root / (stamp if k == 1 else f"{stamp}-{k}")
        try:
            folder.mkdir()
        except FileExistsError:
            continue
        return folder
    raise ValueError(f"--runs-dir {root}: 99 runs started at {stamp} already")


# ---------------------------------------------------------------------------- reading
def history_path(path: str | os.PathLike[str]) -> Path:
    """The log of a run folder (its ``history.jsonl``), or ``path`` itself when it is a file;
    a clear error naming ``path`` when there is none."""
    p = Path(path)
    if p.is_dir():
        log = p / HISTORY_NAME
        if not log.is_file():
            raise HistoryError(
                f"{p}: no {HISTORY_NAME} in this folder (a run folder of graspsplats serve "
                "holds one, under --runs-dir)"
            )
        return log
    if not p.exists():
        raise HistoryError(f"{p}: no such folder or file")
    if not p.is_file():
        raise HistoryError(f"{p}: not a regular file")
    return p


def read_history(path: str | os.PathLike[str]) -> list[dict]:
    """The lines of a history log (a run folder or its ``history.jsonl``), oldest first.
    Raises :class:`HistoryError` naming the file and line for a line that is not a JSON
    object with ``time``, ``role``, ``what``, ``verb`` and ``result`` as written."""
    from robot_io.files import read_bounded

    log = history_path(path)
    try:
        raw = read_bounded(log, MAX_HISTORY_BYTES)
    except (OSError, ValueError) as e:
        raise HistoryError(str(e)) from None
    out = []
    lines = raw.splitlines()
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line.decode("utf-8"))
        except UnicodeDecodeError as e:
            raise HistoryError(f"{log}, line {n}: not UTF-8 text ({e.reason})") from None
        except json.JSONDecodeError as e:
            if n == len(lines) and not raw.endswith(b"\n"):
                raise HistoryError(
                    f"{log}, line {n}: cut off mid-line (the app may be writing it, or stopped "
                    "while it did); the lines before it are whole"
                ) from None
            raise HistoryError(f"{log}, line {n}: not JSON ({e.msg} at column {e.colno})") from None
        except RecursionError:
            raise HistoryError(f"{log}, line {n}: JSON nested too deeply") from None
        why = _bad_entry(entry)
        if why:
            raise HistoryError(f"{log}, line {n}: {why}")
        out.append(entry)
    return out


def _bad_entry(entry: Any) -> str | None:
    if not isinstance(entry, dict):
        return f"a JSON {type(entry).__name__}, not an object"
    for key in ("time", "what", "verb", "result"):
        if not isinstance(entry.get(key), str):
            return f"{key!r} is missing or not text"
    if entry.get("role") not in ROLES:
        return f"role {entry.get('role')!r} is not one of {ROLES}"
    h = entry.get("plan_hash")
    if h is not None and not isinstance(h, str):
        return "'plan_hash' is not text"
    return None


# ---------------------------------------------------------------------------- showing
def entry_words(entry: dict) -> str:
    """One line of the page's History panel (markdown): "`14:02:11` operator · **approval**
    done · plan `1a2b3c4d5e6f` · approved pick the mug"."""
    t = str(entry.get("time", ""))
    clock = t[11:19] if len(t) >= 19 else t
    out = f"`{clock}` {entry.get('role', '?')} · **{entry.get('what', '?')}** {entry['result']}"
    if entry.get("plan_hash"):
        out += f" · plan `{str(entry['plan_hash'])[:12]}`"
    reason = str(entry.get("reason") or "")
    if reason:
        out += " · " + (reason if len(reason) <= 120 else reason[:119] + "…")
    return out


def history_md(entries: list[dict], total: int, folder: Path) -> str:
    """The History panel: the newest of ``entries`` first, under a line that says how many
    of the ``total`` these are and how to print the whole log."""
    head = f"history of this run ({folder}): "
    if not entries:
        return head + "nothing yet"
    head += f"the last {len(entries)} of {total}; `graspsplats log {folder}` prints them all"
    return "\n\n".join([head, *(entry_words(e) for e in reversed(entries))])


def history_table(entries: list[dict]) -> str:
    """The log as a plain-text table (``graspsplats log``): time, role, what, result, plan,
    reason."""
    rows = [("time", "role", "what", "result", "plan", "reason")]
    for e in entries:
        rows.append(
            (
                str(e["time"]).replace("T", " ")[:23],
                str(e["role"]),
                str(e["what"]),
                str(e["result"]),
                str(e.get("plan_hash") or "")[:12],
                " ".join(str(e.get("reason") or "").split()),
            )
        )
    widths = [max(len(r[k]) for r in rows) for k in range(5)]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(r[:5], widths, strict=True)) + "  " + r[5]
        for r in rows
    ).rstrip()
