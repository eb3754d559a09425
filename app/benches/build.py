"""Scene build: time and held-out quality on real 7-Scenes and an optional data set.

Rows: the shared 7-Scenes "redkitchen" sequence (every 4th of its 150 frames, or every 10th
with --quick) and, with --dataset, any data set ``load_any`` reads (e.g. a simulated scan).
The 7-Scenes row says "absent" when ``../shared/data`` (or ``$GRASPSPLATS_SHARED_DATA``)
is missing. Figures are medians over --repeats builds (seeds 0, 1, ...).
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from splat.config import SplatConfig

SEVEN_SCENES = "7scenes_redkitchen_a"


def shared_data_root() -> Path:
    """``$GRASPSPLATS_SHARED_DATA``, else ``<repo>/../shared/data``."""
    env = os.environ.get("GRASPSPLATS_SHARED_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="fewer frames and iterations")
    p.add_argument("--dataset", type=Path, default=None, help="also build this data set")
    p.add_argument("--repeats", type=int, default=1, help="builds per row (median quoted)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--iterations", type=int, default=None, help="override the iterations")
    p.add_argument(
        "--real-iterations",
        type=int,
        default=3000,
        help="iterations for the 7-Scenes row (3000): a real scan needs a longer schedule "
        "than the simulated one to reach its quality target",
    )
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")


def _row(name: str, frames, config: SplatConfig, repeats: int, device: str) -> dict[str, Any]:
    from splat.build import build_scene

    runs = []
    for seed in range(repeats):
        r = build_scene(frames, config, device=device, seed=seed).report
        runs.append(r)
    med = statistics.median

    def m(f):
        vals = [f(r) for r in runs if f(r) is not None]
        return med(vals) if vals else None

    return {
        "name": name,
        "status": "ok",
        "frames": len(frames),
        "train_size": runs[0]["train_size"],
        "gaussians": int(m(lambda r: r["gaussians"])),
        "iterations": runs[0]["iterations"],
        "backend": runs[0]["backend"],
        "init_s": m(lambda r: r["seconds"]["init"]),
        "optimise_s": m(lambda r: r["seconds"]["optimise"]),
        "total_s": m(lambda r: r["seconds"]["total"]),
        "heldout_views": runs[0]["heldout"]["views"],
        "psnr_db": m(lambda r: r["heldout"]["psnr"]),
        "depth_median_abs_mm": (m(lambda r: r["heldout"]["depth_median_abs_m"]) or 0) * 1000,
        "repeats": len(runs),
        "runs": runs,
    }


def base_config(device: str, quick: bool, iterations: int | None) -> SplatConfig:
    """The build settings of every row: the device's defaults, cut down with ``quick`` (a
    smoke run), ``iterations`` overriding both. Public so that ``bench real`` builds its
    7-Scenes row with the same settings as this bench."""
    from splat.config import SplatConfig

    base = SplatConfig.for_device(device)
    if quick:
        base = base.with_overrides(iterations=150, max_gaussians=10_000)
    return base.with_overrides(iterations=iterations)


def seven_scenes_row(
    base: SplatConfig,
    *,
    quick: bool,
    iterations: int | None,
    real_iterations: int,
    repeats: int,
    device: str,
) -> dict[str, Any] | None:
    """The 7-Scenes row (every 4th frame, every 10th with ``quick``), built ``repeats`` times
    with ``base``; the real scan gets ``real_iterations`` unless ``quick`` or an explicit
    ``iterations`` asked otherwise. None when the data set is absent, for the caller to say
    so (``bench build`` and ``bench real`` word their skipped rows differently)."""
    from robot_io.importers import import_7scenes

    seven = shared_data_root() / SEVEN_SCENES
    if not seven.is_dir():
        return None
    stride = 10 if quick else 4
    # 7-Scenes colour comes from the Kinect's separate RGB camera (see import_7scenes).
    ds = import_7scenes(seven, stride=stride, color="kinect-v1")
    real = base if quick or iterations else base.with_overrides(iterations=real_iterations)
    return _row(f"7scenes redkitchen /{stride}", ds.frames, real, repeats, device)


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from robot_io.importers import load_any
    from splat.build import check_device

    torch.set_num_threads(args.threads)
    check_device(args.device)
    base = base_config(args.device, args.quick, args.iterations)
    rows: list[dict[str, Any]] = []
    seven = seven_scenes_row(
        base,
        quick=args.quick,
        iterations=args.iterations,
        real_iterations=args.real_iterations,
        repeats=args.repeats,
        device=args.device,
    )
    if seven is not None:
        rows.append(seven)
    else:
        rows.append(
            {
                "name": "7scenes redkitchen",
                "status": f"absent ({shared_data_root() / SEVEN_SCENES})",
            }
        )
    if args.dataset is not None:
        ds = load_any(args.dataset)
        rows.append(
            _row(f"dataset {args.dataset.name}", ds.frames, base, args.repeats, args.device)
        )
    _print_table(rows)
    return {"device": args.device, "quick": args.quick, "rows": rows}


def _print_table(rows: list[dict[str, Any]]) -> None:
    cols = [
        ("name", "{}", 26), ("frames", "{}", 6), ("train_size", "{}", 10),
        ("gaussians", "{}", 9), ("iterations", "{}", 5), ("init_s", "{:.2f}", 6),
        ("optimise_s", "{:.1f}", 8), ("total_s", "{:.1f}", 7), ("heldout_views", "{}", 4),
        ("psnr_db", "{:.2f}", 7), ("depth_median_abs_mm", "{:.1f}", 8),
    ]  # fmt: skip
    heads = ["data", "frames", "train px", "gaussians", "iters", "init s", "optim s",
             "total s", "held", "PSNR dB", "depth mm"]  # fmt: skip
    print("  ".join(h.rjust(w) for h, (_, _, w) in zip(heads, cols, strict=True)))
    for r in rows:
        if r.get("status") != "ok":
            print(f"{r['name']:>26}  {r['status']}")
            continue
        cells = []
        for key, fmt, w in cols:
            v = r[key]
            if key == "train_size":
                v = f"{v[0]}x{v[1]}"
            cells.append((fmt.format(v) if v is not None else "-").rjust(w))
        print("  ".join(cells))
