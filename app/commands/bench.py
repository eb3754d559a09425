"""``graspsplats bench TARGET``: benchmarks that print a table and write JSON."""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import platform
import time
from pathlib import Path

from app import benches


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("bench", help="run a benchmark (prints a table, writes JSON)")
    targets = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    for info in sorted(pkgutil.iter_modules(benches.__path__), key=lambda m: m.name):
        if info.ispkg:  # app.benches.eval: the benchmarks' evaluation helpers, not a target
            continue
        module = importlib.import_module(f"{benches.__name__}.{info.name}")
        tp = targets.add_parser(info.name, help=(module.__doc__ or "").strip().splitlines()[0])
        tp.add_argument(
            "--json",
            type=Path,
            default=None,
            help="figures JSON (default: <target>.json in --report, else bench-results/)",
        )
        module.add_arguments(tp)
        tp.set_defaults(func=_runner(info.name, module))
    return p


def _runner(name: str, module):
    def run(args: argparse.Namespace) -> int:
        t0 = time.time()
        result = module.run(args)
        result = {
            "benchmark": name,
            "host": {"machine": platform.machine(), "python": platform.python_version()},
            "wall_s": round(time.time() - t0, 3),
            **result,
        }
        folder = getattr(args, "report", None) or Path("bench-results")
        out = args.json or Path(folder) / f"{name}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(json.dumps(result, indent=2, default=float))
        tmp.replace(out)
        print(f"wrote {out}")
        return 0

    return run
