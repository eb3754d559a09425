"""``graspsplats serve``: the operator's web app over one engine (sim, a data set, RealSense).

    graspsplats serve --source sim --robot sim          # the simulated FR3 tabletop
    graspsplats serve --source scan0/ --robot none      # inspect a recorded data set
    graspsplats serve --source realsense --calibration calib.json --robot 172.16.0.2

The page binds 127.0.0.1 unless ``--host`` says otherwise. Moving the robot needs the
operator passcode (``--passcode``, ``$GRASPSPLATS_PASSCODE``, or an 80-bit one generated and
printed at start-up); ``--no-passcode`` lets every client operate and is refused off loopback.
The page saves and loads scenes only inside ``--scenes-dir``. Each run keeps its history
(every verb, approval, motion and refusal; ``graspsplats log``) and a picture of each
approved plan in a new folder under ``--runs-dir``, whose path it prints at start-up; the
page's Export run saves the scene there too. Each motion prints one line,
``executed {JSON}`` (ok, kind, target, lift, hold, reason, plan hash); on the simulator it
carries the simulator's ground truth under ``truth``, as ``graspsplats execute`` does.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import socket
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from app.passcode import UnlockLimitConfig
from app.scene_store import DEFAULT_ROOT as DEFAULT_SCENES_DIR

LOOPBACK = "127.0.0.1"
PASSCODE_ENV = "GRASPSPLATS_PASSCODE"
MIN_PASSCODE_CHARS = 8  # shorter ones are accepted, with a warning
DEFAULT_RUNS_DIR = Path("graspsplats-runs")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        try:
            return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
        except (OSError, ValueError):
            return False


def add_app_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by ``serve`` and ``demo``."""
    p.add_argument(
        "--host",
        default=LOOPBACK,
        help="address to serve on (127.0.0.1; others are reachable by anyone on that network)",
    )
    p.add_argument("--port", type=int, default=8080, help="port to serve on (8080)")
    p.add_argument(
        "--passcode",
        default=None,
        help=f"operator passcode (default ${PASSCODE_ENV}, else a random one printed at start)",
    )
    p.add_argument(
        "--no-passcode",
        action="store_true",
        help="every client may operate the robot (refused unless --host is a loopback address)",
    )
    p.add_argument(
        "--scenes-dir",
        type=Path,
        default=DEFAULT_SCENES_DIR,
        help=f"the folder the page saves scenes in and loads them from ({DEFAULT_SCENES_DIR})",
    )
    p.add_argument(
        "--runs-dir",
        type=Path,
        default=DEFAULT_RUNS_DIR,
        help=f"each run writes its history log in a new folder here ({DEFAULT_RUNS_DIR}/"
        "YYYYmmdd-HHMMSS/history.jsonl; read it with graspsplats log), with a picture of "
        "each approved plan (plans/HASH.png)",
    )
    p.add_argument(
        "--no-plan-pictures",
        action="store_true",
        help="no picture of each approved plan (each is a CPU render beside the motion)",
    )
    p.add_argument("--frames", type=int, default=30, help="wrist frames per simulated scan (30)")
    p.add_argument(
        "--features",
        default="auto",
        choices=("auto", "sim", "maskclip", "none"),
        help="reference features to distil (auto: sim-labels on simulated scans, else none)",
    )
    p.add_argument("--iterations", type=int, default=None, help="optimisation iterations")
    p.add_argument("--max-gaussians", type=int, default=None, help="Gaussian budget")
    p.add_argument("--load", default=None, metavar="SCENE", help="start from a saved scene")
    p.add_argument(
        "--exit-after",
        type=float,
        default=None,
        metavar="SECONDS",
        help="exit this many seconds after start-up work finished (default: until Ctrl+C)",
    )
    p.add_argument(
        "--no-browser-hint", action="store_true", help="don't print the 'open this URL' hint"
    )


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("serve", help="the operator's web app (sim, a data set, or RealSense)")
    p.add_argument(
        "--source",
        default="sim",
        help="sim | sim:SEED | sim:SPEC.json | a data-set folder (a recording, or one RGB-D "
        "frame: color.png + depth.png + intrinsics) | realsense (default sim)",
    )
    p.add_argument(
        "--robot",
        default=None,
        help="sim | none | the FR3's IP (default: sim for --source sim, else none)",
    )
    p.add_argument("--calibration", default=None, help="calibration file (RealSense cameras)")
    p.add_argument(
        "--camera",
        action="append",
        default=[],
        metavar="NAME=SERIAL",
        help="a RealSense camera (repeatable; default: every calibrated camera)",
    )
    p.add_argument("--auto", action="store_true", help="scan and build at start-up")
    add_app_arguments(p)
    p.set_defaults(func=run)
    return p


def make_source(args: argparse.Namespace):
    from app.sources import DatasetSource, RealSource, RealSourceConfig, parse_source

    src = args.source
    robot = args.robot or ("sim" if src.startswith("sim") else "none")
    if src.startswith("sim"):
        if robot not in ("sim", "none"):
            raise ValueError(f"--robot {robot}: the simulated tabletop drives its own FR3 (sim)")
        source = parse_source(src, scan_frames=args.frames)
        if robot == "none":
            source.robot = None
        return source
    if src == "realsense":
        ip = None if robot == "none" else robot
        if robot == "sim":
            raise ValueError("--robot sim needs --source sim")
        return RealSource(
            RealSourceConfig(
                calibration=args.calibration or "", cameras=tuple(args.camera), robot_ip=ip
            )
        )
    if robot != "none":
        raise ValueError(
            f"--robot {robot} with a recorded data set: a recording is not the scene in front "
            "of the arm now; use --source realsense or sim"
        )
    source = parse_source(src)
    assert isinstance(source, DatasetSource)
    return source


def app_config(args: argparse.Namespace):
    from app.engine import AppConfig
    from splat.config import SplatConfig

    splat = SplatConfig()
    if args.iterations is not None:
        splat = replace(splat, iterations=args.iterations)
    if args.max_gaussians is not None:
        splat = replace(splat, max_gaussians=args.max_gaussians)
    return AppConfig(splat=splat, features=args.features)


def resolve_passcode(args: argparse.Namespace) -> tuple[str | None, bool]:
    """The passcode and whether it was generated here (and must be printed)."""
    from app.passcode import generate_passcode

    if args.no_passcode:
        if not is_loopback(args.host):
            raise ValueError(
                f"--no-passcode on {args.host}: anyone on that network could move the robot; "
                "set --passcode (or leave it out to get a generated one)"
            )
        return None, False
    given = args.passcode or os.environ.get(PASSCODE_ENV)
    if given:
        if len(given) < MIN_PASSCODE_CHARS:
            print(
                f"warning: the operator passcode has {len(given)} characters; a short one can be "
                f"guessed (each page may try {UnlockLimitConfig().free_attempts} times, then "
                "waits longer after each miss)",
                file=sys.stderr,
            )
        return given, False
    return generate_passcode(), True


def run_app(args: argparse.Namespace, source_factory, *, auto: bool) -> int:
    """Start the engine and the page; optionally scan and build; serve until Ctrl+C."""
    if args.frames < 2:
        raise ValueError(
            f"--frames must be at least 2 (a scan path needs two ends), got {args.frames}"
        )
    if args.exit_after is not None and args.exit_after < 0:
        raise ValueError(f"--exit-after must be >= 0 seconds, got {args.exit_after}")
    passcode, generated = resolve_passcode(args)
    if not is_loopback(args.host):
        print(
            f"warning: serving on {args.host}: anyone who can reach it sees the scene"
            + (" and, with no passcode, can move the robot" if passcode is None else ""),
            file=sys.stderr,
        )
    from app.engine import Engine
    from app.history import HISTORY_NAME, EventHistory, HistoryLog, new_run_folder
    from app.plan_picture import PlanPictures
    from app.terminal import terminal_progress
    from app.ui import OperatorUI, UIConfig
    from app.viewer import make_server, server_url

    print("starting the engine...", file=sys.stderr, flush=True)
    source = source_factory()  # first: a source that cannot open leaves no run folder behind
    try:
        run_dir = new_run_folder(args.runs_dir)
        history = HistoryLog(run_dir / HISTORY_NAME)
    except BaseException:
        _close_source(source)
        raise
    try:
        engine = Engine(source, app_config(args), listeners=[EventHistory(history)])
    except BaseException:
        history.close()
        _close_source(source)
        raise
    pictures = None if args.no_plan_pictures else PlanPictures(engine, run_dir / "plans")
    if pictures is not None:
        engine.add_listener(pictures)
    bar = terminal_progress()
    done = threading.Event()
    errors: list[str] = []

    def on_event(ev) -> None:
        if ev.kind == "progress":
            d = ev.data
            bar(d["stage"], d["done"], d["total"])
        elif ev.kind == "failed":
            errors.append(ev.message)
            print(ev.message, file=sys.stderr, flush=True)
        measured = None if truth is None else truth.on_event(ev)
        if ev.kind == "executed":  # one line per motion, for logs and scripts
            r = ev.data["result"]
            keys = ("ok", "kind", "target", "lift_m", "held_s", "reason")
            line = {k: r.to_dict()[k] for k in keys}
            line["plan_hash"] = ev.data.get("plan_hash")
            if truth is not None:
                line["truth"] = measured
            print(f"executed {json.dumps(line)}", flush=True)

    # With the simulator, each executed line carries its ground truth (judges only).
    truth = _TaskTruth(engine) if getattr(source, "world", None) is not None else None
    engine.add_listener(on_event)
    server = ui = None
    try:
        server = make_server(args.host, args.port)
        ui = OperatorUI(
            server,
            engine,
            UIConfig(passcode=passcode, scenes_dir=args.scenes_dir),
            history=history,
        )
        url = server_url(server)
        print(f"serving {url}", flush=True)
        print(f"history: {history.path}", flush=True)
        if generated:
            print(f"operator passcode: {passcode}", flush=True)
        if not args.no_browser_hint:
            print(f"open {url} in a browser; Ctrl+C stops", file=sys.stderr, flush=True)
        try:
            if args.load:
                engine.load(args.load)
            elif auto:
                engine.scan()
                engine.build()
            st = engine.state()
            if st.gaussians:
                rep = engine.build_report or {}
                psnr = (rep.get("heldout") or {}).get("psnr")
                quality = f", held-out PSNR {psnr:.1f} dB" if psnr else ""
                if rep and not psnr:
                    quality = ", no view held out to evaluate it"
                print(
                    f"ready: {st.gaussians} Gaussians from {st.frames} "
                    f"frame{'s' if st.frames != 1 else ''}{quality}",
                    flush=True,
                )
        except Exception as e:  # shown in the page too; keep serving so it can be read
            errors.append(str(e))
        done.set()
        if args.exit_after is None:
            while True:
                time.sleep(1.0)
        time.sleep(args.exit_after)
        return 1 if errors else 0
    finally:
        if ui is not None:
            ui.close()
        engine.close()
        if pictures is not None:
            pictures.close()
        history.close()
        if server is not None:
            server.stop()


class _TaskTruth:
    """The simulator's ground truth after each motion (``graspsplats execute``'s ``truth``),
    for the ``executed`` line: a task starts at a grasp, and its later plans (place, release,
    home) are judged against where the objects stood before that grasp's motion began."""

    MOTION_VERBS = ("execute", "execute_chain")
    MAX_PLANS = 64  # plans remembered by hash (a page plans far fewer between two motions)

    def __init__(self, engine):
        from app.commands.execute import _Truth

        self._truth_of, self.engine = _Truth, engine
        self.plans: dict[str, object] = {}  # plan hash -> plan, as planned
        self.before = self.task = _Truth(engine.source)  # poses before a motion / the task
        self.carried_from = None  # poses when a motion began with the hand holding something
        self.done: list = []  # the task's executed plans

    def _remember(self, prepared) -> None:
        self.plans[prepared.plan_hash] = prepared.plan
        while len(self.plans) > self.MAX_PLANS:
            self.plans.pop(next(iter(self.plans)))

    def on_event(self, ev) -> dict | None:
        """Follow the engine's events; the truth report on an ``executed`` one, else None."""
        if ev.kind == "plan":
            self._remember(ev.data["prepared"])
        elif ev.kind == "chain" and ev.data.get("chain") is not None:
            for step in ev.data["chain"].steps:
                self._remember(step)
        elif ev.kind == "started" and ev.verb in self.MOTION_VERBS:
            if not self.engine.state().hand.get("holding"):  # an empty hand: a task may start
                self.before = self._truth_of(self.engine.source)
            else:
                self.carried_from = self._truth_of(self.engine.source)
        elif ev.kind == "executed":
            plan = self.plans.get(ev.data.get("plan_hash"))
            if plan is not None and plan.kind == "grasp":
                self.task, self.done, self.carried_from = self.before, [], None
            if plan is not None:
                self.done.append(plan)
            return self.task.report(self.done, self.engine.config.execute, self.carried_from)
        return None


def run(args: argparse.Namespace) -> int:
    return run_app(args, lambda: make_source(args), auto=args.auto)


def _close_source(source) -> None:
    """Close ``source`` on a failed start (its own error is the one to report)."""
    try:
        source.close()
    except Exception as e:  # the start's error is the one the user needs
        print(f"warning: closing the source failed too: {e}", file=sys.stderr)
