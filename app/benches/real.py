"""Real data: 7-Scenes reconstruction quality and grasp proposals on the real clouds.

The benchmark's real-data section in one target. It runs nothing of its own: the 7-Scenes
row is ``bench build``'s (``seven_scenes_row``: held-out PSNR and median depth error, build
seconds, Gaussians, iterations; every 4th frame and ``--real-iterations``, or every 10th and
the quick schedule with ``--quick``) and the cloud rows are ``bench grasp``'s
(``REAL_CLOUDS``: the GPD mug crop and the GraspNet frame, timed, with a picture each).
On top of those rows it counts the fraction of grasps whose gripper stays above the cloud's
table plane (every box corner at or above it; the sampler's own table test, counted on its
output). The top-10 antipodal fraction is the grasp bench's, from normals estimated afresh
on the raw cloud. Data is read from ``../shared/data`` (``$GRASPSPLATS_SHARED_DATA``
overrides); a data set that is absent gives a skipped row with the reason, not an error (a
user's clone has no shared data). Writes ``real.md``, ``real.png`` and the pictures into
``--report``; ``real.json`` is written by the bench command.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from app import bench_report as rep
from app.benches import build as build_bench
from app.benches import grasp as grasp_bench

TITLE = "Real data (7-Scenes reconstruction, grasps on real clouds)"
# The scene-build issue's targets for its real 7-Scenes subset (every 4th frame).
PSNR_TARGET_DB = 24.0
DEPTH_TARGET_M = 0.02


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: the build bench's quick schedule, one timed run per cloud",
    )
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="timed propose_grasps runs per real cloud, median quoted (default 5, 1 --quick)",
    )
    p.add_argument(
        "--build-repeats", type=int, default=1, help="7-Scenes builds, median quoted (1)"
    )
    p.add_argument("--device", default="cpu", help="cpu or cuda (the 7-Scenes build)")
    p.add_argument("--iterations", type=int, default=None, help="override the iterations")
    p.add_argument(
        "--real-iterations",
        type=int,
        default=3000,
        help="iterations of the 7-Scenes build without --quick (3000, as bench build)",
    )
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--report", type=Path, default=Path("bench-results"), help="report folder")


def skipped_row(name: str, data: str, root: Path) -> dict[str, Any]:
    """The row of a data set that is not under ``root``: a reason, so the report says what
    was not measured instead of leaving it out silently."""
    return {
        "name": name,
        "data": data,
        "status": "skipped",
        "reason": f"data absent: {root / data}",
    }


def reconstruction_rows(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The 7-Scenes build row of ``bench build`` with its settings (or the skipped row)."""
    base = build_bench.base_config(args.device, args.quick, args.iterations)
    row = build_bench.seven_scenes_row(
        base,
        quick=args.quick,
        iterations=args.iterations,
        real_iterations=args.real_iterations,
        repeats=args.build_repeats,
        device=args.device,
    )
    name = "7scenes redkitchen"
    if row is None:
        return [skipped_row(name, build_bench.SEVEN_SCENES, build_bench.shared_data_root())]
    return [{"data": build_bench.SEVEN_SCENES, **row}]


def above_table_fraction(run: grasp_bench.RealCloudRun) -> float | None:
    """Fraction of the run's grasps whose every gripper box corner is at or above the table
    plane (None without grasps): the grasp bench quotes only the lowest corner of all."""
    from grasp.sampler import table_distances

    grasps = run.result.grasps
    if not grasps:
        return None
    T = np.stack([g.T_world_grasp for g in grasps])
    return round(float(np.mean(table_distances(T, run.table_plane, run.config) >= 0.0)), 3)


def grasp_rows(repeats: int, images: Path) -> list[dict[str, Any]]:
    """``bench grasp``'s row per real cloud (pictures into ``images``) plus the fraction of
    grasps above the table; skipped rows for the clouds that are absent."""
    rows = []
    for data, fn in grasp_bench.REAL_CLOUDS:
        run = fn(repeats, images)
        if run is None:
            rows.append(skipped_row(data, data, build_bench.shared_data_root()))
            continue
        rows.append(
            {
                "name": data,
                "data": data,
                "status": "ok",
                **run.row,
                "above_table_fraction": above_table_fraction(run),
            }
        )
    return rows


def _f(v: Any, fmt: str) -> str:
    ok = v is not None and not (isinstance(v, float) and math.isnan(v))
    return fmt.format(v) if ok else "–"


def _mm(metres: float | None) -> str:
    return "–" if metres is None else f"{1000 * metres:.1f}"


RECON_HEAD = [
    "data", "frames", "train px", "Gaussians", "iterations", "build s", "optimise s",
    "held-out views", "PSNR dB", "depth median mm",
]  # fmt: skip
CLOUD_HEAD = [
    "cloud", "points", "part points", "grasps", "median ms", "CPU ms", "above table",
    "antipodal@10", "min table mm", "picture",
]  # fmt: skip


def _recon_cells(r: dict[str, Any]) -> list[Any]:
    return [
        r["name"],
        r["frames"],
        "x".join(map(str, r["train_size"])),
        r["gaussians"],
        r["iterations"],
        _f(r["total_s"], "{:.1f}"),
        _f(r["optimise_s"], "{:.1f}"),
        r["heldout_views"],
        _f(r["psnr_db"], "{:.2f}"),
        _f(r["depth_median_abs_mm"], "{:.1f}"),
    ]


def _cloud_cells(r: dict[str, Any]) -> list[Any]:
    return [
        r["case"],
        r["points"],
        r["part_points"],
        r["grasps"],
        _f(1000 * r["median_s"], "{:.0f}"),
        _f(1000 * r["median_cpu_s"], "{:.0f}"),
        _f(r["above_table_fraction"], "{:.2f}"),
        _f(r.get("top10_antipodal"), "{:.2f}"),
        _mm(r.get("min_table_distance_m")),
        f"![{r['data']}]({Path(r['image']).name})" if r.get("image") else "–",
    ]


def _recon_met(r: dict[str, Any]) -> str:
    psnr, depth = r.get("psnr_db"), r.get("depth_median_abs_mm")
    if psnr is None or depth is None or not (math.isfinite(psnr) and math.isfinite(depth)):
        return "not measured"
    ok = psnr >= PSNR_TARGET_DB and depth / 1000 <= DEPTH_TARGET_M
    return "met" if ok else "not met"


def render_markdown(out: dict[str, Any]) -> str:
    """``real.md``: one table per section, then what was absent."""
    s = out["settings"]
    parts = [f"# {TITLE}\n\n"]
    parts.append(
        f"data root `{out['data_root']}`; {'quick, ' if s['quick'] else ''}"
        f"{s['build_repeats']} build(s) per 7-Scenes row on {s['device']}, median of "
        f"{s['repeats']} timed propose_grasps run(s) per cloud; load average "
        f"{' '.join(out['load_start'])} -> {' '.join(out['load_end'])}\n"
    )
    parts.append("\n## Reconstruction: 7-Scenes redkitchen, held-out views\n\n")
    recon = [r for r in out["reconstruction"]["rows"] if r["status"] == "ok"]
    if recon:
        parts.append(rep.markdown_table(RECON_HEAD, [_recon_cells(r) for r in recon]))
        parts.append(
            "\nPSNR: mean over the held-out views of each view's PSNR over all pixels (peak "
            "1.0); depth: median absolute error over the held-out pixels with sensor depth "
            f"(an empty pixel counts as depth 0). Targets: PSNR >= {PSNR_TARGET_DB:.0f} dB and "
            f"depth <= {100 * DEPTH_TARGET_M:.0f} cm (full schedule): "
            + "; ".join(f"{r['name']}: {_recon_met(r)}" for r in recon)
            + ".\n"
        )
    else:
        parts.append("not measured: the data is absent (below)\n")
    parts.append(
        f"\n## Grasps on real clouds (median of {s['repeats']} run(s); target "
        f"{1000 * out['grasps']['target_s']:.0f} ms)\n\n"
    )
    clouds = [r for r in out["grasps"]["rows"] if r["status"] == "ok"]
    if clouds:
        parts.append(rep.markdown_table(CLOUD_HEAD, [_cloud_cells(r) for r in clouds]))
        parts.append(
            "\nabove table: fraction of the grasps with every gripper box corner at or above "
            "the table plane; antipodal@10: fraction of the top 10 whose contacts are "
            "antipodal (20°) by normals estimated afresh from the raw cloud.\n"
        )
        for r in clouds:
            if r.get("reason"):
                parts.append(f"\n{r['case']}: {r['reason']}\n")
            if "vs_gpd_wall" in r:
                parts.append(f"\n{r['case']}: {r['vs_gpd_wall']}; {r['vs_gpd_geometric']}\n")
    else:
        parts.append("not measured: the data is absent (below)\n")
    parts.append("\n## Absent data\n\n")
    if out["skipped"]:
        parts += [f"- {k['data']}: {k['reason']}\n" for k in out["skipped"]]
    else:
        parts.append("none: every real data set was present\n")
    parts.append(f"\n![plots]({Path(out['plot']).name})\n")
    return "".join(parts)


def plot(path: Path, out: dict[str, Any]) -> Path:
    """``real.png``: grasp time per cloud against the target, the grasps' quality fractions,
    and the 7-Scenes held-out PSNR (with the depth error written on it). A section whose
    data is absent says so in its panel, so the figure always exists."""
    plt = rep._pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13.0, 3.8))
    clouds = [r for r in out["grasps"]["rows"] if r["status"] == "ok"]
    recon = [r for r in out["reconstruction"]["rows"] if r["status"] == "ok"]

    def absent(ax, what: str) -> None:
        ax.text(0.5, 0.5, f"{what}: data absent", ha="center", va="center")
        ax.set_axis_off()

    ax = axes[0]
    if clouds:
        x = range(len(clouds))
        ms = [1000 * r["median_s"] for r in clouds]
        ax.bar(x, ms, color="#4c78a8")
        for i, r in enumerate(clouds):
            ax.text(i, ms[i], f"{r['grasps']} grasps", ha="center", va="bottom")
        ax.axhline(1000 * out["grasps"]["target_s"], color="#e45756", label="target")
        ax.set_ylim(0, 1.15 * max([*ms, 1000 * out["grasps"]["target_s"]]))
        ax.set_xticks(list(x), [r["data"] for r in clouds])
        ax.set_ylabel("median propose_grasps [ms]")
        ax.set_title("grasp time, real clouds")
        ax.legend()
    else:
        absent(ax, "real clouds")
    ax = axes[1]
    if clouds:
        width = 0.38
        for j, (key, label) in enumerate(
            (("above_table_fraction", "above table"), ("top10_antipodal", "antipodal@10"))
        ):
            vals = [r.get(key) or 0.0 for r in clouds]
            ax.bar([i + (j - 0.5) * width for i in range(len(clouds))], vals, width, label=label)
        ax.set_xticks(range(len(clouds)), [r["data"] for r in clouds])
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("fraction")
        ax.set_title("grasp quality, real clouds")
        ax.legend(loc="lower right")
    else:
        absent(ax, "real clouds")
    ax = axes[2]
    if recon:
        psnr = [r["psnr_db"] or 0.0 for r in recon]
        ax.bar(range(len(recon)), psnr, color="#72b7b2")
        for i, r in enumerate(recon):
            depth = _f(r["depth_median_abs_mm"], "{:.1f}")
            ax.text(i, psnr[i], f"{psnr[i]:.2f} dB\ndepth {depth} mm", ha="center", va="bottom")
        ax.set_xticks(range(len(recon)), [f"{r['name']}\n{r['iterations']} it" for r in recon])
        ax.axhline(PSNR_TARGET_DB, color="#e45756", label=f"target {PSNR_TARGET_DB:.0f} dB")
        ax.set_ylim(0, max([*psnr, PSNR_TARGET_DB]) * 1.3 + 1)
        ax.set_ylabel("held-out PSNR [dB]")
        ax.legend(loc="lower right")
        ax.set_title("7-Scenes reconstruction")
    else:
        absent(ax, "7-Scenes")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from splat.build import check_device

    torch.set_num_threads(args.threads)
    check_device(args.device)
    repeats = args.repeats or (1 if args.quick else 5)
    report = Path(args.report)
    load0 = rep.loadavg()
    recon = reconstruction_rows(args)
    clouds = grasp_rows(repeats, report)
    out: dict[str, Any] = {
        "data_root": str(build_bench.shared_data_root()),
        "settings": {
            "quick": args.quick,
            "device": args.device,
            "repeats": repeats,
            "build_repeats": args.build_repeats,
            "iterations": args.iterations,
            "real_iterations": args.real_iterations,
        },
        "load_start": load0,
        "load_end": rep.loadavg(),
        "reconstruction": {"rows": recon},
        "grasps": {"target_s": grasp_bench.TARGET_S, "rows": clouds},
        "skipped": [
            {"data": r["data"], "reason": r["reason"]}
            for r in recon + clouds
            if r["status"] == "skipped"
        ],
        "report": str(report / "real.md"),
        "plot": str(report / "real.png"),
    }
    plot(report / "real.png", out)
    md = render_markdown(out)
    rep.write_markdown(report / "real.md", md)
    print(md, flush=True)
    return out
