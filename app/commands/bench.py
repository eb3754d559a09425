"""``graspsplats bench TARGET``: benchmarks that print a table and write JSON."""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import pkgutil
import platform
import time
import tokenize
from pathlib import Path

from app import benches


class _Targets(argparse._SubParsersAction):
    """The targets' sub-parsers, each filled in (its module imported, its ``add_arguments``
    run) only when the command line chooses it: a benchmark module imports torch, scipy or
    the simulator at its top, and ``graspsplats --help`` or ``bench grasp`` must not pay
    for all of them."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.unfilled: dict[str, argparse.ArgumentParser] = {}

    def fill(self, name: str) -> argparse.ArgumentParser:
        """The target's parser with its arguments (importing its module the first time)."""
        tp = self._name_parser_map[name]
        if self.unfilled.pop(name, None) is not None:
            tp.add_argument(
                "--json",
                type=Path,
                default=None,
                help="figures JSON (default: <target>.json in --report, else bench-results/)",
            )
            _module(name).add_arguments(tp)
        return tp

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        if values and values[0] in self.unfilled:
            self.fill(values[0])
        super().__call__(parser, namespace, values, option_string)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("bench", help="run a benchmark (prints a table, writes JSON)")
    targets = p.add_subparsers(dest="target", metavar="TARGET", required=True, action=_Targets)
    for name, path in benches_targets().items():
        tp = targets.add_parser(name, help=(_docstring(path) or "").strip().splitlines()[0])
        tp.set_defaults(func=_runner(name))
        targets.unfilled[name] = tp
    return p


def benches_targets() -> dict[str, Path]:
    """The targets (the modules of ``app.benches``) by name, sorted, and their source files."""
    found = {}
    for info in sorted(pkgutil.iter_modules(benches.__path__), key=lambda m: m.name):
        if not info.ispkg:  # app.benches.eval: the benchmarks' evaluation helpers, no target
            found[info.name] = Path(info.module_finder.path) / f"{info.name}.py"
    return found


def _module(name: str):
    return importlib.import_module(f"{benches.__name__}.{name}")


def _docstring(path: Path) -> str | None:
    """A module's docstring read from its source without running it: its first statement,
    when that is a string (the tokens before the first other one; no whole-file parse)."""
    parts: list[str] = []
    with tokenize.open(path) as f:
        for tok in tokenize.generate_tokens(f.readline):
            if tok.type == tokenize.STRING:
                parts.append(tok.string)
            elif tok.type not in (tokenize.COMMENT, tokenize.NL, tokenize.ENCODING):
                break
    return ast.literal_eval(" ".join(parts)) if parts else None


def _runner(name: str):
    def run(args: argparse.Namespace) -> int:
        t0 = time.time()
        result = _module(name).run(args)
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
