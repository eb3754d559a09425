"""``graspsplats demo``: the whole flow on the simulated FR3 tabletop, in the browser.

Starts franky-sim's FR3 on a random (``--seed``) or given (``--scene``) tabletop, scans it
through franky, builds the feature Gaussians (sim-labels), and serves the operator's page:
type an object and a part, query, propose grasps, approve one with the operator passcode,
watch the simulated arm execute it. Same engine and page as ``graspsplats serve``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from app.commands.serve import LOOPBACK, add_app_arguments, is_loopback, run_app

__all__ = ["LOOPBACK", "add_parser", "is_loopback"]


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("demo", help="the simulated FR3 tabletop in the operator's web app")
    scene = p.add_mutually_exclusive_group()
    scene.add_argument("--seed", type=int, default=0, help="random scene of this seed (0)")
    scene.add_argument("--scene", type=Path, default=None, help="scene spec JSON to load")
    add_app_arguments(p)
    p.set_defaults(func=_run)
    return p


def _run(args: argparse.Namespace) -> int:
    from app.sources import SimSource, SimSourceConfig

    def source() -> SimSource:
        spec = str(args.scene) if args.scene is not None else None
        return SimSource(SimSourceConfig(seed=args.seed, spec=spec, scan_frames=args.frames))

    return run_app(args, source, auto=True)
