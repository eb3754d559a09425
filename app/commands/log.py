"""``graspsplats log FOLDER``: what a run of the app did, from its history log.

    graspsplats log graspsplats-runs/20261222-141500          # a table, oldest first
    graspsplats log graspsplats-runs/20261222-141500 --json   # the lines as written

FOLDER is a run folder of ``graspsplats serve`` (it holds ``history.jsonl``) or the log
file itself. A line that is not one of the log's is an error naming the file and the line.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "log",
        help="print a run's history: every scan, query, plan, approval and motion",
        description=(
            "Print the history log of a run of graspsplats serve (or demo): one line per "
            "verb that changed the scene or moved the robot, with the role that asked, the "
            "result and its reason, and the plan hash."
        ),
    )
    p.add_argument("folder", type=Path, help="a run folder (under --runs-dir) or its history.jsonl")
    p.add_argument("--json", action="store_true", help="print the log's lines as JSON")
    p.add_argument("--last", type=int, default=None, metavar="N", help="only the last N lines")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from app.history import history_table, read_history

    if args.last is not None and args.last < 1:
        raise ValueError(f"--last must be at least 1, got {args.last}")
    entries = read_history(args.folder)
    if args.last is not None:
        entries = entries[-args.last :]
    if args.json:
        for e in entries:
            print(json.dumps(e, ensure_ascii=False))
    elif entries:
        print(history_table(entries))
    else:
        print(f"{args.folder}: the history is empty")
    return 0
