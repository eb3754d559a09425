"""Latency table of the grasp-success runs (paper: build 60 s, segment 0.8 s, grasp 0.5 s).

Runs nothing itself: it reads the JSON that ``graspsplats bench static`` and ``bench
dynamic`` wrote (``--static`` / ``--dynamic``), pools their per-trial verb timings (build =
features + optimisation per fresh build, segment = object [+ part] query, grasp sampling,
query-to-grasp, plan, the plan's motion preview, and the tracker's rate from the dynamic
trials), and prints one table of median and p10–p90 with the trial counts and each run's
device and load average. Writes
``latency.md`` and ``latency.png`` into ``--report``. Target (issue 9): query-to-grasp
<= 0.2 s on the 2-core CPU (paper 1.3 s on an RTX 4090); the motion preview <= 0.3 s
(issue 25).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from app import bench_report as rep
from app.benches.static import QUERY_TO_GRASP_TARGET_S, latency_rows, unique_builds

PAPER_S = {"build_total": 60.0, "query": 0.8, "grasp": 0.5, "query_to_grasp": 1.3}
STAGES = ("query", "grasp", "query_to_grasp", "plan", "preview")
PREVIEW_TARGET_S = 0.3  # a plan's motion preview (issue 25)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--static", type=Path, default=Path("bench-results/static.json"))
    p.add_argument("--dynamic", type=Path, default=Path("bench-results/dynamic.json"))
    p.add_argument("--report", type=Path, default=Path("bench-results"), help="report folder")


def pooled(runs: dict[str, dict[str, Any]]) -> tuple[dict[str, Any], dict[str, list[float]]]:
    """Spreads and raw samples per stage, pooled over the runs' trials and their builds
    (each built scene once, however many runs reused it)."""
    samples: dict[str, list[float]] = {k: [] for k in ("build_total", *STAGES)}
    rates: list[float] = []
    builds = [b for run in runs.values() for b in run.get("builds", [])]
    samples["build_total"] = [float(b["seconds"]["total"]) for b in unique_builds(builds)]
    for run in runs.values():
        for t in run.get("trials", []):
            for k in STAGES:
                if k in t.get("seconds", {}):
                    samples[k].append(float(t["seconds"][k]))
            tr = t.get("track") or {}
            if tr.get("rate_hz"):
                rates.append(float(tr["rate_hz"]))
    lat = {k: rep.spread(v) for k, v in samples.items()}
    lat["track_rate_hz"] = rep.spread(rates)
    return lat, samples


def _target_line(name: str, spread: dict[str, Any], target_s: float) -> str:
    """ "query-to-grasp median 0.150 s, target <= 0.2 s: met" ("" with no samples)."""
    if not spread["n"]:
        return ""
    met = "met" if spread["median"] <= target_s else "NOT met"
    return f"\n{name} median {spread['median']:.3f} s, target <= {target_s} s: {met}\n"


def run(args: argparse.Namespace) -> dict[str, Any]:
    runs = {}
    for name, path in (("static", args.static), ("dynamic", args.dynamic)):
        if path.exists():
            runs[name] = json.loads(path.read_text())
    if not runs:
        raise FileNotFoundError(
            f"neither {args.static} nor {args.dynamic} exists; run `graspsplats bench static` "
            "(and `bench dynamic`) first"
        )
    lat, samples = pooled(runs)
    rows = []
    for row, key in zip(latency_rows(lat), lat, strict=True):
        paper = PAPER_S.get(key)
        rows.append([*row, "–" if paper is None else f"{paper:g} s"])
    lines = ["# Latency of the grasp-success runs\n"]
    for name, r in runs.items():
        devices = sorted({str(b.get("device")) for b in r.get("builds", [])})
        lines.append(
            f"- {name}: {len(r.get('trials', []))} trials, builds on {', '.join(devices)}, "
            f"load average {' '.join(r.get('load_start', []))} -> "
            f"{' '.join(r.get('load_end', []))}\n"
        )
    lines.append("\n")
    lines.append(rep.markdown_table(["stage", "median [p10–p90]", "n", "paper (GPU)"], rows))
    lines.append(_target_line("query-to-grasp", lat["query_to_grasp"], QUERY_TO_GRASP_TARGET_S))
    lines.append(_target_line("motion preview", lat["preview"], PREVIEW_TARGET_S))
    md = "".join(lines)
    rep.write_markdown(args.report / "latency.md", md)
    rep.plot_latency_boxes(args.report / "latency.png", samples, "per-stage latency (pooled)")
    print(md)
    return {
        "inputs": {k: str(p) for k, p in (("static", args.static), ("dynamic", args.dynamic))},
        "latency": lat,
        "paper_s": PAPER_S,
        "target_query_to_grasp_s": QUERY_TO_GRASP_TARGET_S,
    }
