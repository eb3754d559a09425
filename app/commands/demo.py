"""``graspsplats demo``: the simulated FR3 scans its table while a browser watches.

Starts the simulated world, serves a viser scene with the live robot, runs one scan on the
viewer's worker thread, then shows the camera frusta and the back-projected point cloud.
"""

from __future__ import annotations

import argparse
import ipaddress
import socket
import sys
import threading
import time
from pathlib import Path

LOOPBACK = "127.0.0.1"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("demo", help="scan the simulated table and show it in the browser")
    p.add_argument(
        "--host",
        default=LOOPBACK,
        help="address to serve on (127.0.0.1; others are reachable by anyone on that network)",
    )
    p.add_argument("--port", type=int, default=8080, help="port to serve on (8080)")
    scene = p.add_mutually_exclusive_group()
    scene.add_argument("--seed", type=int, default=0, help="random scene of this seed (0)")
    scene.add_argument("--scene", type=Path, default=None, help="scene spec JSON to load")
    p.add_argument("--frames", type=int, default=30, help="wrist frames to scan (30)")
    p.add_argument(
        "--no-browser-hint", action="store_true", help="don't print the 'open this URL' hint"
    )
    p.add_argument(
        "--exit-after",
        type=float,
        default=None,
        metavar="SECONDS",
        help="exit this many seconds after the scan finished or failed (default: run until Ctrl+C)",
    )
    p.set_defaults(func=_run)
    return p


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


def _run(args: argparse.Namespace) -> int:
    if args.frames < 2:
        raise ValueError(
            f"--frames must be at least 2 (a scan path needs two ends), got {args.frames}"
        )
    if args.exit_after is not None and args.exit_after < 0:
        raise ValueError(f"--exit-after must be >= 0 seconds, got {args.exit_after}")
    if not is_loopback(args.host):
        print(
            f"warning: serving on {args.host}: anyone who can reach it sees the scene and can"
            " start scans (the simulated robot moves)",
            file=sys.stderr,
        )

    from app.viewer import ScanViewer, make_server, server_url
    from robot_io.scan import ScanConfig
    from robot_io.sim.capture import capture_scan
    from robot_io.sim.spec import load_spec, random_spec
    from robot_io.sim.world import SimConfig, SimWorld

    spec = load_spec(args.scene) if args.scene is not None else random_spec(args.seed)
    finished = threading.Event()

    def on_event(kind: str, state) -> None:
        if kind == "progress":
            print(f"\r{state.status}", end="", file=sys.stderr, flush=True)
        elif kind == "ready":
            print(f"\r{state.status}", file=sys.stderr, flush=True)
            print(state.status, flush=True)
            finished.set()
        elif kind == "error":
            print(f"\nscan failed: {state.error}", file=sys.stderr, flush=True)
            finished.set()

    print("starting the simulated world...", file=sys.stderr, flush=True)
    world = SimWorld(spec, SimConfig()).start()
    server = viewer = None
    try:
        server = make_server(args.host, args.port)
        table = spec.table
        viewer = ScanViewer(
            server,
            lambda progress: capture_scan(world, ScanConfig(frames=args.frames), progress=progress),
            read_q=world.joint_positions,
            T_world_base=world.T_world_base,
            table={
                "center_xy_m": table.center_xy_m,
                "size_xy_m": table.size_xy_m,
                "height_m": table.height_m,
                "color": table.color,
            },
            on_event=on_event,
        ).start()
        url = server_url(server)
        print(f"serving {url}", flush=True)
        if not args.no_browser_hint:
            print(f"open {url} in a browser; Ctrl+C stops", file=sys.stderr, flush=True)
        viewer.request_scan()
        while not finished.wait(0.2):
            pass
        if args.exit_after is None:
            while True:
                time.sleep(1.0)
        time.sleep(args.exit_after)
        return 1 if viewer.state.error else 0
    finally:
        # Joints first (they read the world), then the world, so a scan in flight fails fast
        # instead of keeping the worker alive, then the server.
        if viewer is not None and viewer.joints is not None:
            viewer.joints.stop()
        world.stop()
        if viewer is not None:
            viewer.close()
        if server is not None:
            server.stop()
