"""Start-up (issue 26): the CLI's parser is built from light modules, a benchmark target's
module is imported only when it is chosen, ``graspsplats grasp`` on a point cloud never
imports torch, and the first-run warm-up leaves no numba kernel to compile."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from app.cli import build_parser
from app.commands import bench as bench_cmd

REPO = Path(__file__).resolve().parents[2]

# Each of these costs 0.3-3 s of CPU to import; a parser must not need any of them.
HEAVY = ("torch", "numba", "mujoco", "open3d", "scipy", "cv2", "sklearn", "matplotlib")


def _modules_after(code: str) -> set[str]:
    """The modules loaded after ``code`` ran in a fresh interpreter (the repository first
    on the path, as ``python -m app.cli`` has it)."""
    probe = f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, check=True
    )
    return set(json.loads(out.stdout.splitlines()[-1]))


def _heavy(mods: set[str]) -> list[str]:
    return sorted(m for m in mods if m.split(".")[0] in HEAVY)


def test_building_the_parser_imports_no_heavy_module() -> None:
    mods = _modules_after("import app.cli\napp.cli.build_parser()")
    assert _heavy(mods) == []
    # ...nor the benchmarks, nor the layers' heavy modules
    assert sorted(m for m in mods if m.startswith("app.benches.")) == []
    assert {"grasp.sampler", "splat.ply", "splat.raster", "robot_io.dataset"} & mods == set()


def test_a_chosen_bench_target_gets_its_arguments_and_no_other_is_imported() -> None:
    mods = _modules_after(
        "import app.cli\n"
        "a = app.cli.build_parser().parse_args(['bench', 'capture', '--quick', '--frames', '7'])\n"
        "assert a.quick and a.frames == 7 and a.json is None and callable(a.func), a"
    )
    assert sorted(m for m in mods if m.startswith("app.benches.")) == ["app.benches.capture"]


def test_no_bench_target_imports_a_heavy_module_for_its_arguments() -> None:
    """`graspsplats bench TARGET --help` imports TARGET's module: its top stays light."""
    mods = _modules_after(
        "import app.cli\n"
        "from app.commands import bench\n"
        "for name in sorted(bench.benches_targets()):\n"
        "    bench._module(name).add_arguments(__import__('argparse').ArgumentParser())"
    )
    assert _heavy(mods) == []
    assert len([m for m in mods if m.startswith("app.benches.")]) >= 5


def _targets() -> bench_cmd._Targets:
    bench = next(
        a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    ).choices["bench"]
    return next(a for a in bench._actions if isinstance(a, bench_cmd._Targets))


def test_each_target_parser_is_what_its_module_adds() -> None:
    """Filled lazily, a target's parser has --json then its module's own arguments (as the
    eager loop built it), and its one-line help is its module's docstring's first line."""
    targets = _targets()
    help_lines = {a.dest: a.help for a in targets._choices_actions}
    assert set(targets.unfilled) == set(targets.choices) and len(targets.choices) >= 5
    for name in sorted(targets.choices):
        module = bench_cmd._module(name)
        eager = argparse.ArgumentParser(prog=targets.choices[name].prog)
        eager.add_argument(
            "--json",
            type=Path,
            default=None,
            help="figures JSON (default: <target>.json in --report, else bench-results/)",
        )
        module.add_arguments(eager)
        assert targets.fill(name).format_help() == eager.format_help(), name
        assert help_lines[name] == module.__doc__.strip().splitlines()[0], name
    assert targets.unfilled == {}


def test_docstring_reader_matches_the_interpreter(tmp_path) -> None:
    for src, doc in [
        ('# a comment\n\n"""One line.\n\nMore."""\nimport os\n', "One line.\n\nMore."),
        ("r'raw \\d' 'joined'\nx = 1\n", "raw \\djoined"),
        ("import os\n'not a docstring'\n", None),
        ("", None),
    ]:
        path = tmp_path / "m.py"
        path.write_text(src)
        assert bench_cmd._docstring(path) == doc, src
        namespace: dict = {}
        exec(compile(src, str(path), "exec"), namespace)
        assert namespace.get("__doc__") == doc, src


def test_grasp_on_a_point_cloud_does_not_import_torch(tmp_path) -> None:
    from grasp.cloud import write_ply
    from grasp.synthetic import synthetic_mug

    path = write_ply(tmp_path / "mug.ply", synthetic_mug(1500, seed=1).points)
    out = tmp_path / "out.json"
    mods = _modules_after(
        "import contextlib, io, app.cli\n"
        "buf = io.StringIO()\n"
        "with contextlib.redirect_stdout(buf):\n"
        f"    rc = app.cli.main(['grasp', {str(path)!r}, '--samples', '40', '--json'])\n"
        f"open({str(out)!r}, 'w').write(buf.getvalue())\n"
        "assert rc == 0, rc"
    )
    assert "grasps" in json.loads(out.read_text())
    assert "grasp.kernels" in mods  # it did run the sampler...
    assert not {m for m in mods if m.split(".")[0] == "torch"}  # ...without torch
    assert "splat.ply" not in mods


def _dispatchers() -> dict[str, object]:
    """Every numba kernel of the project's compiled modules, by qualified name."""
    import numba.core.registry

    import grasp.kernels
    import splat.raster.numba_backend

    found = {}
    for mod in (grasp.kernels, splat.raster.numba_backend):
        for name, obj in vars(mod).items():
            if isinstance(obj, numba.core.registry.CPUDispatcher):
                found[f"{mod.__name__}.{name}"] = obj
    return found


def test_warm_up_leaves_no_kernel_uncompiled() -> None:
    """After the warm-up (``make setup``) the work of a build (optimise on the numba
    rasteriser) and of a grasp needs no kernel signature that it did not compile or load:
    a fresh clone compiles nothing in its first demo."""
    import torch

    from app.warmup import warm_up
    from grasp import GraspConfig, propose_grasps
    from grasp.synthetic import synthetic_mug
    from splat.config import SplatConfig
    from splat.init import initialise
    from splat.optimise import optimise
    from splat.raster import rasterize
    from tests.splat.test_init import plane_frames

    lines: list[str] = []

    class Lines:
        def write(self, text: str) -> None:
            lines.append(text)

        def flush(self) -> None:
            pass

    seconds = warm_up(Lines())
    assert len(seconds) == 2 and all(s >= 0 for s in seconds.values())
    assert sum("numba:" in t for t in lines) == 2  # one progress line per stage
    kernels = _dispatchers()
    # Kernels called only from other kernels (and inline="always" helpers) get no signature
    # of their own when their callers load from the cache: count those called from Python.
    assert len(kernels) >= 10 and sum(bool(d.signatures) for d in kernels.values()) >= 8
    before = {k: set(d.signatures) for k, d in kernels.items()}

    frames = plane_frames(n=3, width=32, height=24)
    cfg = SplatConfig(
        max_gaussians=150, init_stride=2, iterations=2, train_max_width=32, latent_dim=4
    )
    scene = initialise(frames, cfg)
    used: list[str] = []

    def spy(*args, **kwargs):
        out = rasterize(*args, **kwargs)
        used.append(out.backend)
        return out

    r = optimise(scene, frames, cfg, seed=0, rasterizer=spy)
    assert set(used) == {"numba"}  # the build's kernels did run
    mug = synthetic_mug(1500, seed=3)
    propose_grasps(mug.points, mug.labels > 0, config=GraspConfig(num_samples=30))
    assert torch.isfinite(scene.means).all()
    after = {k: set(d.signatures) for k, d in kernels.items()}
    assert {k: after[k] - before[k] for k in kernels if after[k] != before[k]} == {}
    assert np.isfinite(r.losses).all()
