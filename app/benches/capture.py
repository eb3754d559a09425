"""Simulated capture: time per stage of a 30-frame scan of seed 0, and the set loads."""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="scene seed (0)")
    p.add_argument("--frames", type=int, default=30, help="wrist frames (30)")
    p.add_argument("--repeats", type=int, default=3, help="runs; medians are reported (3)")
    p.add_argument("--quick", action="store_true", help="one run of 6 frames")


def run(args: argparse.Namespace) -> dict:
    from robot_io.dataset import load_dataset
    from robot_io.scan import ScanConfig
    from robot_io.sim.session import capture_dataset
    from robot_io.sim.spec import random_spec

    frames, repeats = (6, 1) if args.quick else (args.frames, args.repeats)
    runs = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "scan"
            report = capture_dataset(
                random_spec(args.seed), out, scan=replace(ScanConfig(), frames=frames)
            )
            t = time.perf_counter()
            ds = load_dataset(out)
            load_s = time.perf_counter() - t
            runs.append({**report.seconds, "load": load_s, "frames_loaded": len(ds.frames)})
    keys = ["start", "scan", "save", "total", "load"]
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    print(f"capture --seed {args.seed} --frames {frames}: {repeats} run(s), median seconds")
    print("| stage | median s | min s | max s |")
    print("|---|---|---|---|")
    for k in keys:
        vals = [r[k] for r in runs]
        print(f"| {k} | {med[k]:.2f} | {min(vals):.2f} | {max(vals):.2f} |")
    target = 60.0
    print(f"target: total < {target:.0f} s -> {'met' if med['total'] < target else 'NOT met'}")
    return {
        "seed": args.seed,
        "wrist_frames": frames,
        "frames_loaded": runs[0]["frames_loaded"],
        "repeats": repeats,
        "runs": runs,
        "median_s": med,
        "target_total_s": target,
        "target_met": med["total"] < target,
    }
