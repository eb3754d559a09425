"""``graspsplats`` command line.

Each sub-command lives in its own module under ``app/commands`` and exposes
``add_parser(subparsers) -> argparse.ArgumentParser`` whose parser sets ``func(args) -> int``.
Benchmarks are sub-commands of ``graspsplats bench`` and live under ``app/benches``.

Building the parser imports every command module, so their top-level imports are light
ones only (no torch, numba, scipy, open3d, cv2, mujoco: those are imported by the code that
runs); a bench module is imported only when its target is chosen. ``--help`` costs ~0.35 s
of CPU; ``tests/app/test_startup.py`` checks what building the parser imports.
"""

from __future__ import annotations

import os

# torch's OpenMP threads otherwise spin between operations and starve the numba rasteriser's
# threads on small CPUs; this must be set before torch is first imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import importlib
import json
import pkgutil
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from app import commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="graspsplats",
        description="Part-level robot grasping on 3-D feature Gaussians.",
    )
    parser.add_argument(
        "--debug",
        action="store_true",
        help="on an error, print the full traceback as well as the one-line message",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"graspsplats {args.command}: error: {describe_error(e, args)}", file=sys.stderr)
        return 1


def describe_error(e: BaseException, args: argparse.Namespace | None = None) -> str:
    """One line for the user: what went wrong, naming the input.

    Library errors (``ValueError``, ``FileNotFoundError``, ``RuntimeError``) already say what
    was wrong with which input and are shown as they are. An ``OSError`` is shown with its
    file; a JSON or text-decoding error, which does not know its file, with the command's
    inputs. Anything else is unexpected: its type and message, the inputs, and a pointer to
    ``--debug`` for the traceback.
    """
    inputs = _inputs(args)
    where = f" (reading {', '.join(inputs)})" if inputs else ""
    if isinstance(e, json.JSONDecodeError):
        msg = f"invalid JSON at line {e.lineno} column {e.colno} ({e.msg}){where}"
    elif isinstance(e, UnicodeDecodeError):
        msg = f"a file is not {e.encoding} text ({e.reason} at byte {e.start}){where}"
    elif isinstance(e, (ValueError, RuntimeError)):
        msg = str(e) or f"{type(e).__name__}{where}"
    elif isinstance(e, OSError) and e.filename is not None:
        names = [str(e.filename)] + ([str(e.filename2)] if e.filename2 is not None else [])
        msg = f"{' -> '.join(names)}: {e.strerror or type(e).__name__}"
    elif isinstance(e, FileNotFoundError):
        msg = str(e) or f"file not found{where}"
    else:
        text = str(e) if not isinstance(e, KeyError) else repr(e.args[0]) if e.args else ""
        inp = f"reading {', '.join(inputs)}; " if inputs else ""
        msg = f"{type(e).__name__}: {text} ({inp}run with --debug for the traceback)"
    return " ".join(line.strip() for line in msg.splitlines() if line.strip())


def _inputs(args: argparse.Namespace | None, limit: int = 3) -> list[str]:
    """The paths among a command's arguments: what an error without a file name was reading."""
    out: list[str] = []
    for key, value in vars(args or argparse.Namespace()).items():
        if key in _NOT_INPUTS:
            continue
        for v in value if isinstance(value, (list, tuple)) else (value,):
            if isinstance(v, Path) or (isinstance(v, str) and v and _exists(v)):
                out.append(str(v))
    return out[:limit]


# Arguments that are not inputs: the CLI's own, and the files commands write.
_NOT_INPUTS = frozenset({"func", "command", "debug", "out", "dest", "save", "image", "json"})


def _exists(text: str) -> bool:
    try:
        return Path(text).exists()
    except (OSError, ValueError):  # a name too long, or with a NUL in it
        return False


if __name__ == "__main__":
    sys.exit(main())
