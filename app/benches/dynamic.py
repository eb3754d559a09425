"""Dynamic grasp success in franky-sim: the object is moved while the tracker runs, then grasped.

Same arrangements, builds, trials and success criterion as ``graspsplats bench static``
(see its docstring); in each trial, after the saved scene is loaded into a fresh world:
query the object (object level), start the engine's tracker (the fixed "left" camera),
move the object smoothly as a person would (``SimSource.move_object`` over ``--duration``
simulated seconds), let the tracker see it settle, stop it, then query the object (and part)
again on the moved Gaussians, propose, plan and execute. Motions, as in ``bench track``
(``robot_io.sim.motions.motion_increments``): easy = translate 10 cm, medium = rotate 180°
about the vertical, hard = translate 10 cm and rotate 90°. No occluder is placed for
"hard" (the track bench's occluder is placed for its own fixed scene; in random
arrangements a teleported mug would make the scene stale). The translation goes along
+y or -y, whichever keeps the object farther from the others' start positions.

Also reported: the tracked pose error at the end (tracker's motion vs the simulator's) and
the tracker's update rate. Writes ``dynamic.md``, ``dynamic_success.png`` and
``dynamic_latency.png`` into ``--report``. Targets (issue 9): easy >= 90 %, medium >= 80 %,
hard >= 70 %.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from app import bench_report as rep
from app.benches import static as st
from robot_io.sim.motions import motion_transform

MOTIONS = ("easy", "medium", "hard")
TARGETS = {"easy": 0.90, "medium": 0.80, "hard": 0.70}
DEFAULT_PAIRS = ("mug", "screwdriver", "block", "mug/handle")
QUICK_PAIRS = ("mug",)


def add_arguments(p: argparse.ArgumentParser) -> None:
    st.add_common_arguments(p, default_seeds=3)
    p.add_argument(
        "--motion", nargs="+", default=["all"], choices=(*MOTIONS, "all"), help="motions to run"
    )
    p.add_argument("--duration", type=float, default=3.0, help="motion length [sim s]")
    p.add_argument("--settle", type=float, default=1.0, help="tracking after the motion [sim s]")


def translation_sign(
    start_xy: np.ndarray,  # [2]
    others_xy: np.ndarray,  # [K,2]
    shift_xy: np.ndarray,  # [2]
) -> float:
    """+1 or -1: the direction of ``shift_xy`` that ends farther from the nearest other
    object (ties: +1)."""
    if len(others_xy) == 0 or not np.any(shift_xy):
        return 1.0
    d = {
        s: float(np.min(np.linalg.norm(others_xy - (start_xy + s * shift_xy), axis=1)))
        for s in (1.0, -1.0)
    }
    return 1.0 if d[1.0] >= d[-1.0] else -1.0


def make_mover(motion: str, duration_s: float, settle_s: float):
    """``before_grasp`` for :func:`app.benches.static.run_trial`: select, track, move."""

    def before_grasp(eng, src, trial: st.Trial) -> str | None:
        from track.rigid import pose_error

        trial.motion = motion
        qr = eng.query(trial.object)
        if qr.reason:
            return f"query before the move: {qr.reason}"
        T0 = src.object_pose(trial.object)
        others = np.array(
            [src.object_pose(n)[:2, 3] for n in src.world.object_names if n != trial.object]
        ).reshape(-1, 2)
        T = motion_transform(motion)
        T = motion_transform(motion, translation_sign(T0[:2, 3], others, T[:2, 3]))
        try:
            eng.track_start()
        except Exception as e:
            return f"track_start: {e}"
        try:
            src.move_object(trial.object, T, duration_s=duration_s)
            src.sleep(settle_s)
        finally:
            eng.track_stop()
            # A step can outlast track_stop's join on a loaded CPU; execute refuses while
            # the tracker runs, and the final pose is only known once it has stopped.
            t_end = time.monotonic() + 120.0
            while eng.tracking and time.monotonic() < t_end:
                time.sleep(0.05)
        if eng.tracking:
            return "the tracker did not stop within 120 s of track_stop"
        info = eng.state().track or {}
        T1 = src.object_pose(trial.object)
        T_est = np.asarray(info.get("T_total", np.eye(4))) @ T0
        e_t, e_r = pose_error(T_est, T1)
        moved_t, moved_r = pose_error(T0, T1)
        trial.track = {
            "status": info.get("status"),
            "cameras": info.get("cameras"),
            "reason": info.get("reason"),
            "steps": info.get("steps"),
            "lost_steps": info.get("lost_steps"),
            "rate_hz": info.get("rate_hz"),
            "final_err_cm": round(100 * e_t, 2),
            "final_err_deg": round(e_r, 2),
            "moved_cm": round(100 * moved_t, 2),
            "moved_deg": round(moved_r, 2),
            "searches": info.get("searches"),
            "turns_applied": info.get("turns_applied"),
            "last_search": info.get("settle"),
        }
        if info.get("status") == "error":
            return f"tracking failed: {info.get('reason')}"
        return None

    return before_grasp


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    torch.set_num_threads(args.threads)
    os.environ.setdefault("MUJOCO_GL", "egl")
    if args.pairs is None and not args.quick:
        args.pairs = list(DEFAULT_PAIRS)
    s = st.settings_from(args, default_seeds=3, quick_pairs=QUICK_PAIRS)
    motions = MOTIONS if "all" in args.motion else tuple(dict.fromkeys(args.motion))
    config = st.app_config(s)
    load0 = rep.loadavg()
    trials: list[st.Trial] = []
    builds = []
    progress_log = rep.start_jsonl(args.report / "dynamic-trials.jsonl")
    for seed in s.seeds:
        ss = st.prepare_seed(seed, s, config, st._print)
        builds.append(ss.build)
        for motion in motions:
            mover = make_mover(motion, args.duration, args.settle)
            for obj, part in s.pairs:
                t = st.run_trial(ss, obj, part, s, config, before_grasp=mover)
                trials.append(t)
                rep.append_jsonl(progress_log, t.to_dict())
                st._print(
                    f"  {motion} {obj}{'/' + part if part else ''}: "
                    f"{'OK' if t.success else 'fail'} [{t.stage}] {t.reason or ''} "
                    f"track {t.track}"
                )
    per_motion = {
        m: rep.rate(
            sum(t.success for t in trials if t.motion == m), sum(1 for t in trials if t.motion == m)
        )
        for m in motions
    }
    overall = rep.rate(sum(t.success for t in trials), len(trials))
    infra = sum(1 for t in trials if not t.success and st.is_infrastructure(t.reason))
    lat = st.latency_summary(trials, builds)
    lat["track_rate_hz"] = rep.spread(
        [t.track["rate_hz"] for t in trials if t.track and t.track.get("rate_hz")]
    )
    track_err = {
        m: {
            "cm": rep.spread(
                [t.track["final_err_cm"] for t in trials if t.motion == m and t.track]
            ),
            "deg": rep.spread(
                [t.track["final_err_deg"] for t in trials if t.motion == m and t.track]
            ),
        }
        for m in motions
    }
    load1 = rep.loadavg()
    md = _markdown(s, motions, per_motion, overall, lat, track_err, trials, load0, load1, args)
    if infra:
        md += (
            f"\n{infra} failure(s) were the simulated robot's plumbing (lost connection, "
            "gripper command failed), counted as failures above.\n"
        )
    args.report.mkdir(parents=True, exist_ok=True)
    rep.write_markdown(args.report / "dynamic.md", md)
    rep.plot_success_bars(
        args.report / "dynamic_success.png",
        {**per_motion, "overall": overall},
        "dynamic grasp success",
        TARGETS,
    )
    rep.plot_latency_boxes(
        args.report / "dynamic_latency.png",
        {k: [t.seconds[k] for t in trials if k in t.seconds] for k in ("query", "grasp", "plan")},
        "dynamic: per-stage latency after the move",
    )
    st._print(md)
    return {
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(s).items()},
        "motions": list(motions),
        "duration_s": args.duration,
        "load_start": load0,
        "load_end": load1,
        "success": {"motions": per_motion, "overall": overall, "infrastructure_failures": infra},
        "tracking_error": track_err,
        "latency": lat,
        "targets": TARGETS,
        "builds": builds,
        "trials": [t.to_dict() for t in trials],
        "report": str(args.report / "dynamic.md"),
    }


def _markdown(s, motions, per_motion, overall, lat, track_err, trials, load0, load1, args) -> str:
    out = ["# Dynamic grasping (franky-sim)\n"]
    out.append(
        f"seeds {list(s.seeds)}, pairs {[o + ('/' + p if p else '') for o, p in s.pairs]}, "
        f"motions {list(motions)} over {args.duration} sim s, {s.scan_frames} wrist frames, "
        f"{s.iterations} iterations; load average {' '.join(load0)} -> {' '.join(load1)}\n"
    )
    rows = []
    for m in motions:
        r, tgt = per_motion[m], TARGETS[m]
        e = track_err[m]
        met = "–" if r["rate"] is None else ("yes" if r["rate"] >= tgt else "no")
        err = "–" if not e["cm"]["n"] else f"{e['cm']['median']:.2f} cm / {e['deg']['median']:.1f}°"
        rows.append([m, rep.fmt_rate(r), f">= {100 * tgt:.0f} %", met, err])
    rows.append(["overall", rep.fmt_rate(overall), "", "", ""])
    out.append("\n## Success\n")
    out.append(
        rep.markdown_table(["motion", "success", "target", "met", "track error (median)"], rows)
    )
    out.append("\n## Latency after the move (median [p10–p90])\n")
    out.append(rep.markdown_table(["stage", "seconds", "n"], st.latency_rows(lat)))
    out.append("\n## Trials\n")
    out.append(rep.markdown_table(st.TRIAL_HEAD, st.trial_rows(trials)))
    return "".join(out)
