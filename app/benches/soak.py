"""Soak: the operator app on franky-sim, two viewers connected, operator loops for M minutes.

One process runs what ``graspsplats demo`` runs: the engine on the simulated tabletop (a mug
beside a screwdriver) and the operator page's server, with two viewers connected over the
page's websocket that read every scene message the page sends them. A scripted operator
drives the engine, loop after loop: query the mug → propose grasps → plan the top one →
approve and execute it → put it back (or release it) → home; then track the mug while the
simulator moves it 2 cm (alternately one way and back) and re-optimise the moved region.

It reports every loop's result, the process's resident memory and thread count at the start
and the end (growth target <= 5 %: reported, not asserted), and the median / p95 / max
latency of each verb. Features are sim-labels (simulator ground truth) and the grasp judge
is the simulator's (the mug's lift): the loop results depend on them. The scene is built
once (``--scan-frames``, ``--iterations``) and kept in ``--cache`` for later runs.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import os
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from app import bench_report as rep

# The browser test's tabletop: a mug in easy reach beside a screwdriver (tests/app/conftest).
SPEC = {
    "name": "soak",
    "objects": [
        {"type": "mug", "name": "mug", "xy_m": [0.5, 0.12], "yaw_deg": -90},
        {"type": "screwdriver", "name": "screwdriver", "xy_m": [0.5, -0.15], "yaw_deg": 0},
    ],
}
TARGET = "mug"  # grasped whole: by its handle the pinch moves in the hand (commit c39a41c)
MEMORY_GROWTH_TARGET = 0.05  # resident memory may grow this much over the soak
TRACK_SHIFT_M = 0.02  # the simulator moves the tracked mug this far each loop [m]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--minutes", type=float, default=30.0, help="soak length [min] (30)")
    p.add_argument("--loops", type=int, default=0, help="stop after this many loops (0: none)")
    p.add_argument("--viewers", type=int, default=2, help="connected viewers (2)")
    p.add_argument(
        "--cache",
        type=Path,
        default=Path("bench-results/soak-scene"),
        help="where the built scene is kept between runs",
    )
    p.add_argument("--scan-frames", type=int, default=12, help="wrist frames of the scan (12)")
    p.add_argument("--iterations", type=int, default=400, help="optimisation iterations (400)")
    p.add_argument("--report", type=Path, default=Path("bench-results"), help="report folder")


# ---------------------------------------------------------------------------- the process
def process_sample() -> dict[str, Any]:
    """Resident memory [MiB] and thread counts (OS threads and Python's) of this process,
    after a garbage collection (what is still reachable, not what waits to be freed)."""
    gc.collect()
    out: dict[str, Any] = {"python_threads": threading.active_count()}
    try:
        with open("/proc/self/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key == "VmRSS":
                    out["rss_mib"] = round(int(value.split()[0]) / 1024, 1)
                elif key == "Threads":
                    out["os_threads"] = int(value)
    except OSError:  # not Linux: memory unknown
        out.setdefault("rss_mib", None)
        out.setdefault("os_threads", None)
    return out


# ---------------------------------------------------------------------------- the summary
def verb_latencies(loops: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per verb, over every call in ``loops``: n, failures, median, p95 and max [s]."""
    times: dict[str, list[float]] = {}
    failed: dict[str, int] = {}
    for loop in loops:
        for call in loop["verbs"]:
            times.setdefault(call["verb"], []).append(float(call["s"]))
            failed[call["verb"]] = failed.get(call["verb"], 0) + (not call["ok"])
    out = {}
    for verb, v in times.items():
        s = rep.spread(v)
        out[verb] = {
            "n": s["n"],
            "failed": failed[verb],
            "median_s": round(s["median"], 4),
            "p95_s": round(rep.percentile(v, 0.95), 4),
            "max_s": round(s["max"], 4),
        }
    return out


def summarize(
    loops: Sequence[Mapping[str, Any]], start: Mapping[str, Any], end: Mapping[str, Any]
) -> dict[str, Any]:
    """The soak's figures from its loop records and the process samples at its start and end
    (:func:`process_sample`): loops passed, per-verb latency, memory growth, threads."""
    growth = None
    if start.get("rss_mib") and end.get("rss_mib") is not None:
        growth = round((end["rss_mib"] - start["rss_mib"]) / start["rss_mib"], 4)
    failures: dict[str, int] = {}
    for loop in loops:
        if not loop["ok"]:
            failures[loop["failed_verb"]] = failures.get(loop["failed_verb"], 0) + 1
    # The first loop fills the caches a process keeps (the query engine, torch's pools):
    # growth from after it is the one a leak makes.
    warm = loops[0].get("rss_mib") if loops else None
    warm_growth = None
    if warm and end.get("rss_mib") is not None:
        warm_growth = round((end["rss_mib"] - warm) / warm, 4)
    return {
        "loops": len(loops),
        "loops_ok": sum(1 for loop in loops if loop["ok"]),
        "failures_by_verb": failures,
        "latency": verb_latencies(loops),
        "rss_mib": {"start": start.get("rss_mib"), "after_loop_1": warm, "end": end.get("rss_mib")},
        "rss_growth": growth,
        "rss_growth_after_loop_1": warm_growth,
        "rss_growth_target": MEMORY_GROWTH_TARGET,
        "rss_growth_within_target": None if growth is None else growth <= MEMORY_GROWTH_TARGET,
        "os_threads": {"start": start.get("os_threads"), "end": end.get("os_threads")},
        "python_threads": {"start": start.get("python_threads"), "end": end.get("python_threads")},
    }


def format_table(summary: Mapping[str, Any]) -> str:
    """The summary as the markdown the bench prints: loops, memory, threads, latency."""
    n, ok = summary["loops"], summary["loops_ok"]
    mem, th, pth = summary["rss_mib"], summary["os_threads"], summary["python_threads"]
    growth = _pct(summary["rss_growth"])
    verdict = {None: "unknown", True: "within", False: "NOT within"}[
        summary["rss_growth_within_target"]
    ]
    fails = ", ".join(f"{n} {verb}" for verb, n in sorted(summary["failures_by_verb"].items()))
    lines = [
        f"loops: {ok}/{n} passed" + (f" (failed at: {fails})" if fails else "") + "\n",
        f"resident memory: {mem['start']} -> {mem['end']} MiB ({growth}; {verdict} the "
        f"{100 * summary['rss_growth_target']:.0f} % target); after loop 1 "
        f"{mem['after_loop_1']} MiB, growth since {_pct(summary['rss_growth_after_loop_1'])}\n",
        f"threads: OS {th['start']} -> {th['end']}, Python {pth['start']} -> {pth['end']}\n\n",
    ]
    rows = [
        [
            verb,
            s["n"],
            s["failed"],
            f"{s['median_s']:.3f}",
            f"{s['p95_s']:.3f}",
            f"{s['max_s']:.3f}",
        ]
        for verb, s in summary["latency"].items()
    ]
    headers = ["verb", "n", "failed", "median [s]", "p95 [s]", "max [s]"]
    lines.append(rep.markdown_table(headers, rows))
    return "".join(lines)


def _pct(fraction: float | None) -> str:
    return "–" if fraction is None else f"{100 * fraction:+.1f} %"


# ---------------------------------------------------------------------------- viewers
@functools.cache
def _scene_message_types() -> frozenset[str]:
    """viser's messages that draw the 3-D scene: nodes made (Gaussians, meshes, frames, ...),
    moved, shown or hidden, removed."""
    from viser import _messages as vm

    made = {
        name
        for name, cls in vars(vm).items()
        if isinstance(cls, type) and issubclass(cls, vm._CreateSceneNodeMessage)
    }
    changed = {
        "SetPositionMessage",
        "SetOrientationMessage",
        "SetSceneNodeVisibilityMessage",
        "SceneNodeUpdateMessage",
        "RemoveSceneNodeMessage",
    }
    return frozenset(made | changed)


class Viewer:
    """A viewer as the page is one: it joins over viser's websocket with its first camera
    message, then reads everything the server sends (it counts the messages by type) until
    closed. It never presses anything."""

    def __init__(self, port: int, timeout_s: float = 30.0):
        import msgspec
        import viser
        from websockets.sync.client import connect

        from app.viewer import camera_message

        self.ws = connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            open_timeout=timeout_s,
        )
        self.ws.send(msgspec.msgpack.encode(camera_message((1.4, 0.0, 0.8), (0.5, 0.0, 0.0))))
        self.windows = 0  # websocket messages (each a window of viser messages)
        self.bytes = 0
        self.types: dict[str, int] = {}
        self._lock = threading.Lock()
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="soak-viewer", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        import msgspec
        import zstandard

        unzip = zstandard.ZstdDecompressor()
        while not self._stop.is_set():
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception as e:  # closed by the server, or by close()
                if not self._stop.is_set():
                    self.error = f"{type(e).__name__}: {e}"
                return
            if isinstance(raw, str):
                continue
            self.windows += 1
            self.bytes += len(raw)
            # viser's wire format: sizes of the msgpack (plain, zstd), then the payload.
            plain, packed = (int.from_bytes(raw[k : k + 8], "little") for k in (0, 8))
            body = msgspec.msgpack.decode(unzip.decompress(raw[16 : 16 + packed], plain))
            with self._lock:  # counts() reads them from another thread
                for m in body.get("messages", ()):
                    kind = m.get("type", "?") if isinstance(m, dict) else "?"
                    self.types[kind] = self.types.get(kind, 0) + 1

    def counts(self) -> dict[str, Any]:
        with self._lock:
            types = dict(self.types)
        scene = sum(v for k, v in types.items() if k in _scene_message_types())
        return {
            "windows": self.windows,
            "bytes": self.bytes,
            "messages": sum(types.values()),
            "scene_messages": scene,
            "splats_messages": types.get("GaussianSplatsMessage", 0),
            "error": self.error,
        }

    def wait_for_scene(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.counts()["scene_messages"]:
            if self.error or time.monotonic() > deadline:
                raise RuntimeError(
                    f"a soak viewer got no scene within {timeout_s:g} s: {self.error}"
                )
            time.sleep(0.05)

    def close(self) -> None:
        self._stop.set()
        self.ws.close()
        self._thread.join(timeout=5)


# ---------------------------------------------------------------------------- one loop
class _LoopFailedError(Exception):
    pass


def _call(record: dict, verb: str, fn: Callable[[], Any], judge=None) -> Any:
    """Run ``fn``, timed, into ``record["verbs"]``; ``judge(out) -> reason | None`` says
    whether what it returned is a failure. A failure ends the loop (raises _LoopFailedError)."""
    t0 = time.perf_counter()
    try:
        out = fn()
        why = None if judge is None else judge(out)
    except Exception as e:
        out, why = None, f"{type(e).__name__}: {e}"
    record["verbs"].append(
        {"verb": verb, "s": round(time.perf_counter() - t0, 4), "ok": why is None, "note": why}
    )
    if why is not None:
        raise _LoopFailedError(verb, why)
    return out


def _executed(result) -> str | None:
    return None if result.ok else (result.reason or "failed")


def _run_plan(record: dict, engine, name: str, plan_fn: Callable[[], Any]) -> Any:
    prepared = _call(record, f"plan_{name}", plan_fn)
    return _call(record, f"execute_{name}", lambda: engine.execute(prepared.plan_hash), _executed)


def _recover(record: dict, engine) -> None:
    """After a failed step: let go of what the hand holds and go home, so the next loop
    starts as the first did (the calls are timed like any other)."""
    if engine.tracking:
        engine.track_stop()
    try:
        if engine.held is not None:
            _run_plan(record, engine, "release", engine.plan_release)
        _run_plan(record, engine, "home", engine.plan_home)
    except _LoopFailedError:
        pass


def operator_loop(engine, world, index: int) -> dict[str, Any]:
    """One scripted operator loop (see the module's doc); its record."""
    rec: dict[str, Any] = {"loop": index, "ok": True, "failed_verb": None, "error": None}
    rec["verbs"] = []
    t0 = time.perf_counter()
    try:
        _call(rec, "query", lambda: engine.query(TARGET), lambda q: q.reason)
        _call(
            rec,
            "propose_grasps",
            engine.propose_grasps,
            lambda g: g.reason if not g.grasps else None,
        )
        _run_plan(rec, engine, "grasp", lambda: engine.plan_grasp(0))
        rec["lift_m"] = engine.last_execution.lift_m  # simulator ground truth
        _run_plan(rec, engine, "put_back", engine.plan_put_back)
        _run_plan(rec, engine, "home", engine.plan_home)
        mug = world.object_pose(TARGET)[:3, 3]
        rec["mug_xy_m"] = [round(float(v), 4) for v in mug[:2]]  # simulator ground truth
        _call(rec, "track_start", engine.track_start)
        T = np.eye(4)
        T[1, 3] = TRACK_SHIFT_M * (1 if index % 2 == 0 else -1)  # there, then back
        _call(
            rec,
            "move_object",
            lambda: engine.submit("move_object", name=TARGET, T=T, duration_s=1.0).result(),
        )
        world.wait_sim(0.3)
        info = _call(rec, "track_stop", lambda: _track_stopped(engine), _tracked)
        rec["track_status"] = None if info is None else info.get("status")
        _call(rec, "refine", engine.refine)
    except _LoopFailedError as e:
        rec["ok"], rec["failed_verb"], rec["error"] = False, e.args[0], e.args[1]
        _recover(rec, engine)
    rec["seconds"] = round(time.perf_counter() - t0, 3)
    return rec


def _track_stopped(engine, timeout_s: float = 120.0) -> dict | None:
    """Stop tracking and wait for its last look (the search at rest) to end: until then the
    engine refuses re-optimising. The session's final info."""
    engine.track_stop()
    deadline = time.monotonic() + timeout_s
    while engine.tracking:
        if time.monotonic() > deadline:
            raise TimeoutError(f"tracking did not stop within {timeout_s:g} s")
        time.sleep(0.05)
    return engine.state().track


def _tracked(info) -> str | None:
    if info is None:
        return "no tracking session"
    return None if info.get("status") not in ("error",) else info.get("reason") or "error"


# ---------------------------------------------------------------------------- the run
def _scene_ready(engine, cache: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Load the kept scene, or scan, build and keep it; what was done and how long it took."""
    t0 = time.perf_counter()
    scene = cache / "scene"
    if (scene / "scene.json").exists():
        engine.load(scene)
        return {"scene": str(scene), "built": False, "seconds": round(time.perf_counter() - t0, 1)}
    engine.scan()
    engine.build()
    tmp = Path(tempfile.mkdtemp(dir=cache, prefix=".scene-"))
    engine.save(tmp / "scene")
    os.replace(tmp / "scene", scene)  # whole or not at all: a killed build keeps no half scene
    tmp.rmdir()
    return {"scene": str(scene), "built": True, "seconds": round(time.perf_counter() - t0, 1)}


def run(args: argparse.Namespace) -> dict[str, Any]:
    if not args.minutes > 0 and args.loops <= 0:
        raise ValueError(f"--minutes must be > 0 (got {args.minutes}) unless --loops is set")
    if args.viewers < 0:
        raise ValueError(f"--viewers must be >= 0, got {args.viewers}")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dataclasses import replace

    from app.engine import AppConfig, Engine
    from app.passcode import generate_passcode
    from app.sources import SimSource, SimSourceConfig
    from app.ui import OperatorUI, UIConfig
    from app.viewer import make_server
    from splat.config import SplatConfig

    cache = args.cache
    cache.mkdir(parents=True, exist_ok=True)
    spec = cache / "spec.json"
    if not spec.exists():
        tmp = spec.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(SPEC))
        tmp.replace(spec)
    elif json.loads(spec.read_text()) != SPEC:
        raise ValueError(f"--cache {cache}: its spec.json is not the soak's tabletop; use another")
    args.report.mkdir(parents=True, exist_ok=True)
    log = rep.start_jsonl(args.report / "soak-loops.jsonl")
    config = AppConfig(
        splat=replace(SplatConfig(), iterations=args.iterations), features="sim", preview_every=0
    )
    source = SimSource(SimSourceConfig(spec=str(spec), scan_frames=args.scan_frames))
    loops: list[dict[str, Any]] = []
    load = {"start": rep.loadavg()}
    with Engine(source, config) as engine:
        setup = _scene_ready(engine, cache, args)
        server = make_server("127.0.0.1", 0)
        scenes = Path(tempfile.mkdtemp(prefix="soak-scenes-"))
        ui = OperatorUI(server, engine, UIConfig(passcode=generate_passcode(), scenes_dir=scenes))
        viewers = [Viewer(server.get_port()) for _ in range(args.viewers)]
        try:
            for v in viewers:  # each has its first scene before the clock starts
                v.wait_for_scene()
            start = process_sample()
            viewers_start = [v.counts() for v in viewers]
            t_end = time.monotonic() + 60.0 * args.minutes if args.minutes > 0 else math.inf
            while time.monotonic() < t_end and (args.loops <= 0 or len(loops) < args.loops):
                rec = operator_loop(engine, source.world, len(loops))
                rec.update(process_sample())
                loops.append(rec)
                rep.append_jsonl(log, rec)
                mark = "ok" if rec["ok"] else f"FAILED at {rec['failed_verb']}: {rec['error']}"
                print(f"loop {rec['loop']}: {rec['seconds']:.1f} s, {rec['rss_mib']} MiB, {mark}")
            end = process_sample()
            viewers_end = [v.counts() for v in viewers]
        finally:
            for v in viewers:
                v.close()
            ui.close()
            server.stop()
    load["end"] = rep.loadavg()
    summary = summarize(loops, start, end)
    summary["viewers"] = [
        {"start": a, "end": b, "received_during_soak": b["messages"] - a["messages"]}
        for a, b in zip(viewers_start, viewers_end, strict=True)
    ]
    table = format_table(summary)
    viewer_lines = "".join(
        f"viewer {k}: {v['received_during_soak']} messages during the soak "
        f"({v['end']['scene_messages']} scene messages, {v['end']['bytes'] / 1e6:.1f} MB in all)"
        + (f"; error: {v['end']['error']}" if v["end"]["error"] else "")
        + "\n"
        for k, v in enumerate(summary["viewers"])
    )
    md = (
        "# Soak (franky-sim, sim-labels features: simulator ground truth)\n\n"
        f"{args.minutes:g} min asked, {len(loops)} loops; scene "
        f"{'built' if setup['built'] else 'loaded'} in {setup['seconds']} s; load average "
        f"{' '.join(load['start'])} -> {' '.join(load['end'])} ({os.cpu_count()} CPUs)\n\n"
        f"{table}\n{viewer_lines}"
    )
    rep.write_markdown(args.report / "soak.md", md)
    print(md)
    return {
        "minutes": args.minutes,
        "setup": setup,
        "load_average": load,
        "cpus": os.cpu_count(),
        "features": "sim-labels (simulator ground truth)",
        "summary": summary,
        "process": {"start": start, "end": end},
        "loops": loops,
    }
