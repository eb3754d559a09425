"""Static grasp success in franky-sim (paper Table 1): object- and part-level, with latencies.

Protocol (issue 9; paper §4: top grasp, no retry). Per seed, a random tabletop arrangement
(``robot_io.sim.spec.random_spec``: cabinet, mug, screwdriver, pan, toy block) is scanned
with the wrist camera and built into a feature Gaussian scene through the engine
(``app.engine.Engine``: scan, build, with the sim-labels features). One build per seed is
saved and reused: each object–part pair then gets a fresh simulated world of the same seed
(a lift leaves the object in the hand), an engine that loads the saved scene and the scan's
frames, and one trial through the engine's verbs:

    query(object[, part]) -> propose_grasps -> plan_grasp -> execute

``plan_grasp`` refuses grasps the arm cannot reach; the harness plans the proposals in
score order until one is reachable (at most ``--max-plans``; no motion happens before that)
and executes that one once. Success: the execution's own criterion (the asked object lifted
>= 5 cm and held >= 3 s, judged on the simulator's ground-truth pose), and for part-level
pairs also the fingers touching the asked part (``SimWorld.finger_contacts``) while held.
The drawer handle is not scored: it is a pull, not a lift.

Also per seed: 3-D IoU of the object / part selections against the per-Gaussian ground
truth, and the point-based baseline (``app.benches.eval.baseline_points``: the same features
lifted to back-projected depth points, fused in voxels, no optimisation, queried the same
way) on the same pairs, scored the same way against its per-point ground truth.

Latency (median and p10–p90 over the trials, wall time of each engine verb as the operator
waits for it): build (features + optimisation), query, grasp sampling, query-to-grasp
(query + grasp), plan. Timings are on whatever CPU runs it; the load average is recorded.
Writes ``bench-results/static.json`` (by the bench command), ``static.md`` and plots
``static_success.png`` / ``static_latency.png`` into ``--report`` (``bench-results/``).
Targets (issue 9): object >= 95 %, part >= 85 %, overall >= 90 %, query-to-grasp <= 0.2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app import bench_report as rep

OBJECT_PAIRS = ("mug", "screwdriver", "pan", "block")
PART_PAIRS = ("mug/handle", "screwdriver/handle", "pan/handle")
QUICK_PAIRS = ("mug", "mug/handle")
# Build ablations (issue 9): name -> (what changes, AppConfig edit, SplatConfig edit).
ABLATIONS: dict[str, tuple[str, dict, dict]] = {
    "init-random": ("Gaussians start at random, not from depth", {}, {"init": "random"}),
    "lambda-2": ("part-loss weight λ = 2.0 (paper) instead of 0.5", {"lambda_part": 2.0}, {}),
    "no-depth-loss": ("no depth term in the optimisation (λ_depth = 0)", {}, {"lambda_depth": 0.0}),
    "no-lift": ("distilled latents only, no feature lifting", {"lift_features": False}, {}),
}  # fmt: skip
# Objects that cannot be lifted: a drawer handle is pulled (a different success criterion).
NOT_LIFTABLE = ("drawer",)
TARGETS = {"object": 0.95, "part": 0.85, "overall": 0.90}
QUERY_TO_GRASP_TARGET_S = 0.2


# ---------------------------------------------------------------------------- arguments
def add_common_arguments(p: argparse.ArgumentParser, default_seeds: int) -> None:
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: 1 seed, 1-2 pairs (full-size build, reused from --scenes when kept)",
    )
    p.add_argument(
        "--seeds", type=int, default=None, help=f"random arrangements (default {default_seeds})"
    )
    p.add_argument("--first-seed", type=int, default=0, help="first arrangement's seed")
    p.add_argument(
        "--pairs",
        nargs="+",
        default=None,
        help="OBJECT or OBJECT/PART (default: objects "
        f"{' '.join(OBJECT_PAIRS)} and parts {' '.join(PART_PAIRS)})",
    )
    p.add_argument("--scan-frames", type=int, default=None, help="wrist frames (default 30)")
    p.add_argument(
        "--iterations", type=int, default=None, help="optimisation iterations (default 600)"
    )
    p.add_argument(
        "--max-gaussians", type=int, default=None, help="Gaussian budget (default 20000)"
    )
    p.add_argument("--max-plans", type=int, default=5, help="proposals tried for reachability")
    p.add_argument(
        "--scenes",
        type=Path,
        default=Path("bench-results/success-scenes"),
        help="where each seed's scan and scene are kept and reused",
    )
    p.add_argument("--rebuild", action="store_true", help="ignore kept scans and scenes")
    p.add_argument("--report", type=Path, default=Path("bench-results"), help="report folder")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument(
        "--ablation",
        choices=sorted(ABLATIONS),
        default=None,
        help="build with one setting changed (scenes kept apart; the default run's scans are "
        "replayed when kept): " + "; ".join(f"{k}: {v[0]}" for k, v in sorted(ABLATIONS.items())),
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p, default_seeds=3)
    p.add_argument("--no-baseline", action="store_true", help="skip the point-based baseline")


def parse_pairs(texts: Sequence[str]) -> list[tuple[str, str]]:
    """``["mug", "mug/handle"]`` -> ``[("mug", ""), ("mug", "handle")]``; refuses unliftable
    objects and malformed texts with the reason."""
    out = []
    for t in texts:
        obj, sep, part = str(t).strip().partition("/")
        obj, part = obj.strip(), part.strip()
        if not obj or (sep and not part) or "/" in part:
            raise ValueError(f"--pairs {t!r}: expected OBJECT or OBJECT/PART (e.g. mug/handle)")
        if obj in NOT_LIFTABLE:
            raise ValueError(
                f"--pairs {t!r}: the {obj} is not lifted (its handle is pulled); the lift "
                "criterion does not apply"
            )
        out.append((obj, part))
    return out


@dataclass(frozen=True)
class Settings:
    """What one benchmark invocation runs."""

    seeds: tuple[int, ...]
    pairs: tuple[tuple[str, str], ...]
    scan_frames: int
    iterations: int
    max_gaussians: int
    max_plans: int
    scenes: Path
    rebuild: bool
    quick: bool
    ablation: str | None = None


def settings_from(args: argparse.Namespace, default_seeds: int, quick_pairs=QUICK_PAIRS):
    # --quick keeps the full-size build: smaller ones were measured not to give a queryable
    # scene (seed 0; 12 frames / 150 iterations: the mug query is empty; 20 frames / 300
    # iterations: mug IoU 0.02), and the kept seed-0 scene of a full run is then reused.
    quick = bool(args.quick)
    n = args.seeds if args.seeds is not None else (1 if quick else default_seeds)
    if n < 1:
        raise ValueError(f"--seeds {n}: need at least one arrangement")
    pairs = args.pairs or (quick_pairs if quick else (*OBJECT_PAIRS, *PART_PAIRS))
    return Settings(
        seeds=tuple(range(args.first_seed, args.first_seed + n)),
        pairs=tuple(parse_pairs(pairs)),
        scan_frames=args.scan_frames or 30,
        iterations=args.iterations or 600,
        max_gaussians=args.max_gaussians or 20_000,
        max_plans=max(1, args.max_plans),
        scenes=args.scenes,
        rebuild=bool(args.rebuild),
        quick=quick,
        ablation=getattr(args, "ablation", None),
    )


def app_config(s: Settings):
    from app.engine import AppConfig
    from splat.config import SplatConfig

    splat = replace(SplatConfig(), iterations=s.iterations, max_gaussians=s.max_gaussians)
    app_edit: dict = {}
    if s.ablation is not None:
        _, app_edit, splat_edit = ABLATIONS[s.ablation]
        splat = replace(splat, **splat_edit)
    return AppConfig(splat=splat, features="sim", preview_every=0, **app_edit)


# ---------------------------------------------------------------------------- judging
def judge(
    executed_ok: bool,
    contacts: set[str] | frozenset[str],
    obj: str,
    part: str,
) -> tuple[bool, bool | None]:
    """(success, touched the asked part or None for object-level). Object-level success is
    the execution's criterion (lifted and held); part-level also needs a finger on
    ``obj/part`` while held."""
    if not part:
        return bool(executed_ok), None
    touched = f"{obj}/{part}" in contacts
    return bool(executed_ok) and touched, touched


def level(part: str) -> str:
    return "part" if part else "object"


# ---------------------------------------------------------------------------- sources
class ReplayScan:
    """A source whose ``scan`` returns frames already taken of the same arrangement; every
    other attribute is the wrapped source's (robot, world, live cameras, ground truth)."""

    def __init__(self, inner: Any, frames: Sequence[Any]):
        self._inner = inner
        self._frames = list(frames)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def scan(self, progress: Callable = lambda *a: None) -> list:
        progress("scan", len(self._frames), len(self._frames))
        return list(self._frames)


@dataclass
class SeedScene:
    """One arrangement's scan and saved scene."""

    seed: int
    frames: list
    scene_dir: Path
    objects: tuple[str, ...]
    build: dict  # seconds, gaussians, heldout, cached
    scan_s: float | None


def scene_key(seed: int, s: Settings) -> str:
    key = f"seed{seed}-f{s.scan_frames}-i{s.iterations}-g{s.max_gaussians}"
    return key if s.ablation is None else f"{key}-{s.ablation}"


def build_config(config) -> dict:
    """What a kept scene must have been built with to be reused (JSON-normalised)."""
    from app.engine import feature_config

    return json.loads(
        json.dumps(
            {"splat": asdict(config.splat), "features": asdict(feature_config(config))},
            default=str,
        )
    )


def _stored_build_config(info: dict) -> object:
    """A kept scene's ``build_config``, its SplatConfig fields under their current names."""
    from splat.config import renamed_fields

    stored = info.get("build_config")
    if isinstance(stored, dict) and isinstance(stored.get("splat"), dict):
        stored = {**stored, "splat": renamed_fields(stored["splat"])}
    return stored


def prepare_seed(seed: int, s: Settings, config, progress: Callable[[str], None]) -> SeedScene:
    """Scan and build arrangement ``seed`` through the engine (or reuse the kept ones)."""
    from app.engine import Engine
    from app.sources import SimSource, SimSourceConfig
    from robot_io.dataset import load_dataset, save_dataset

    out = s.scenes / scene_key(seed, s)
    info_path = out / "bench.json"
    want = build_config(config)
    info = json.loads(info_path.read_text()) if info_path.exists() else None
    if info is not None and not s.rebuild and _stored_build_config(info) != want:
        progress(f"seed {seed}: the kept scene {out} was built with other settings; rebuilding")
    elif info is not None and not s.rebuild:
        frames = list(load_dataset(out / "scan").frames)
        progress(f"seed {seed}: reusing the kept scan and scene {out}")
        return SeedScene(
            seed,
            frames,
            out / "scene",
            tuple(info["objects"]),
            {**info["build"], "seed": seed, "key": out.name, "cached": True},
            info.get("scan_s"),
        )
    src = SimSource(SimSourceConfig(seed=seed, scan_frames=s.scan_frames))
    # A scene built with other settings is rebuilt from the same scan when one is kept (this
    # seed's, or the default run's for an ablation), so variants differ only in the build.
    kept = [out / "scan", s.scenes / scene_key(seed, replace(s, ablation=None)) / "scan"]
    kept = [k for k in kept if (k / "dataset.json").exists() and not s.rebuild]
    if kept:
        progress(f"seed {seed}: building from the kept scan {kept[0]}")
        src = ReplayScan(src, load_dataset(kept[0]).frames)
    else:
        progress(f"seed {seed}: scanning {s.scan_frames} frames and building")
    with Engine(src, config) as eng:
        t0 = time.perf_counter()
        frames = eng.scan()
        scan_s = time.perf_counter() - t0
        eng.build()
        r = eng.build_report or {}
        build = {
            "seconds": r.get("seconds", {}),
            "gaussians": r.get("gaussians"),
            "heldout_psnr_db": (r.get("heldout") or {}).get("psnr"),
            "device": r.get("device"),
            "seed": seed,
            "key": out.name,
            "load_after": rep.loadavg(),
            "built_at": time.strftime("%Y-%m-%d %H:%M:%S"),
            "cached": False,
        }
        objects = tuple(src.world.object_names)
        eng.save(out / "scene")
    save_dataset(frames, out / "scan", overwrite=True)
    info = {
        "seed": seed,
        "objects": list(objects),
        "build": build,
        "scan_s": round(scan_s, 3),
        "scan_replayed": str(kept[0]) if kept else None,
        "build_config": want,
    }
    info_path.write_text(json.dumps(info, indent=2))
    return SeedScene(seed, list(frames), out / "scene", objects, build, scan_s)


# ---------------------------------------------------------------------------- one trial
@dataclass
class Trial:
    """One attempt: what was asked, what happened, how long each verb took."""

    seed: int
    object: str
    part: str
    level: str
    success: bool = False
    stage: str = ""  # where it stopped: query | grasp | plan | execute | done
    reason: str | None = None
    lifted: bool | None = None  # the execution's own criterion
    part_contact: bool | None = None
    contacts: list[str] = field(default_factory=list)
    lift_m: float | None = None
    held_s: float | None = None
    n_grasps: int = 0
    grasp_index: int | None = None
    plans_tried: int = 0
    iou_object: float | None = None
    iou_part: float | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    motion: str | None = None
    track: dict | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _timed(seconds: dict, key: str, fn: Callable, *a: Any) -> Any:
    t0 = time.perf_counter()
    try:
        return fn(*a)
    finally:
        seconds[key] = round(time.perf_counter() - t0, 4)


def run_trial(
    ss: SeedScene,
    obj: str,
    part: str,
    s: Settings,
    config,
    *,
    before_grasp: Callable[[Any, Any, Trial], str | None] | None = None,
) -> Trial:
    """One trial in a fresh world of ``ss.seed``; ``before_grasp(engine, source, trial)``
    (dynamic) runs after the scene is loaded and may return a failure reason. An exception
    anywhere (a robot command failing, say) fails this trial with its message, not the run."""
    t = Trial(ss.seed, obj, part, level(part), stage="setup")
    if obj not in ss.objects:
        t.reason = f"no {obj!r} in arrangement {ss.seed} ({', '.join(ss.objects)})"
        return t
    try:
        _trial_body(t, ss, s, config, before_grasp)
    except Exception as e:
        t.success = False
        t.reason = f"{t.stage} raised {type(e).__name__}: {e}"
    return t


def _trial_body(t: Trial, ss: SeedScene, s: Settings, config, before_grasp) -> None:
    from app.engine import Engine, VerbRefusedError
    from app.sources import SimSource, SimSourceConfig
    from splat.ground_truth import scene_ground_truth, selection_iou

    obj, part = t.object, t.part
    src = SimSource(SimSourceConfig(seed=ss.seed, scan_frames=s.scan_frames))
    with Engine(ReplayScan(src, ss.frames), config) as eng:
        eng.scan()
        _timed(t.seconds, "load", eng.load, ss.scene_dir)
        if before_grasp is not None:
            t.stage = "track"
            why = before_grasp(eng, src, t)
            if why:
                t.reason = why
                return
        t.stage = "query"
        qr = _timed(t.seconds, "query", eng.query, obj, part)
        gt = scene_ground_truth(eng.scene)
        if gt is not None:
            om = gt.object_mask(obj)
            if om is not None:
                t.iou_object = _rounded(selection_iou(qr.object, om, gt.known))
            pm = gt.part_mask(f"{obj}/{part}") if part else None
            if pm is not None and qr.part is not None:
                t.iou_part = _rounded(selection_iou(qr.part, pm, gt.known))
        if qr.reason:
            t.reason = qr.reason
            return
        t.stage = "grasp"
        g = _timed(t.seconds, "grasp", eng.propose_grasps)
        t.seconds["query_to_grasp"] = round(t.seconds["query"] + t.seconds["grasp"], 4)
        t.n_grasps = len(g.grasps)
        if not g.grasps:
            t.reason = f"no grasp: {g.reason}"
            return
        t.stage = "plan"
        plan, errors, t0 = None, [], time.perf_counter()
        for i in range(min(s.max_plans, len(g.grasps))):
            t.plans_tried = i + 1
            try:
                plan = eng.plan_grasp(i)
                t.grasp_index = i
                if plan.preview is not None:  # the motion preview, within the plan's time
                    t.seconds["preview"] = round(plan.preview.seconds, 4)
                break
            except (VerbRefusedError, ValueError, RuntimeError) as e:
                errors.append(f"grasp {i}: {e}")
        t.seconds["plan"] = round(time.perf_counter() - t0, 4)
        if plan is None:
            t.reason = f"no reachable plan among the top {t.plans_tried}: " + "; ".join(errors[:2])
            return
        t.stage = "execute"
        res = _timed(t.seconds, "execute", eng.execute, plan.plan_hash)
        contacts = set(src.world.finger_contacts())
        t.contacts = sorted(contacts)
        t.lifted, t.lift_m, t.held_s = bool(res.ok), res.lift_m, round(float(res.held_s), 3)
        t.success, t.part_contact = judge(res.ok, contacts, obj, part)
        t.stage = "done"
        if not res.ok:
            t.reason = f"execution: {res.reason}"
        elif part and not t.part_contact:
            touched = sorted(contacts) or "nothing"
            t.reason = f"lifted, but the fingers touch {touched}, not {obj}/{part}"


# ---------------------------------------------------------------------------- baseline
def segmentation_rows(ss: SeedScene, pairs, config, with_baseline: bool) -> list[dict]:
    """3-D IoU of the Gaussian queries and of the point-based baseline, per pair."""
    from app.benches.eval.baseline_points import PointQuery, lift_point_features
    from splat.features.sim_labels import SimLabelFeatures
    from splat.ground_truth import scene_ground_truth, selection_iou
    from splat.ply import load_scene
    from splat.query import SceneQuery

    scene = load_scene(ss.scene_dir)
    gt = scene_ground_truth(scene)
    if gt is None:
        return []
    q = SceneQuery(scene, config=config.query)
    pq = cloud = None
    if with_baseline:
        source = SimLabelFeatures()
        cloud = lift_point_features(ss.frames, source)
        pq = PointQuery(cloud, source.text_encoder(), config.query)
    rows = []
    for obj, part in pairs:
        om = gt.object_mask(obj)
        if om is None:
            continue
        so = q.object(obj, instance=0)
        row = {
            "seed": ss.seed,
            "pair": f"{obj}/{part}" if part else obj,
            "level": level(part),
            "gaussians_iou": _rounded(selection_iou(so, om, gt.known)),
            "gaussians_query_s": round(so.seconds, 4),
        }
        if part:
            pm = gt.part_mask(f"{obj}/{part}")
            if pm is None:
                continue
            sp = q.part(part, so)
            row["gaussians_iou"] = _rounded(selection_iou(sp, pm, gt.known))
            row["gaussians_query_s"] = round(so.seconds + sp.seconds, 4)
        if pq is not None and cloud.truth is not None:
            bt = cloud.truth
            bo = pq.object(obj)
            bm = bt.object_mask(obj)
            if part:
                bp = pq.part(part, bo)
                bm = bt.part_mask(f"{obj}/{part}")
                row["points_query_s"] = round(bo.seconds + bp.seconds, 4)
                bo = bp
            else:
                row["points_query_s"] = round(bo.seconds, 4)
            row["points_iou"] = None if bm is None else _rounded(selection_iou(bo, bm, bt.known))
            row["points"] = len(cloud)
            row["points_lift_s"] = round(cloud.seconds, 3)
        row["gaussians"] = len(scene)
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------- summaries
# Failures of the simulated robot's plumbing rather than of the method (seen under heavy CPU
# load): counted in the rates, and also listed so a reader can discount them.
# The simulator's plumbing under a busy CPU, not the method: the UDP link to franky-sim timing
# out, or its real-time loop falling below a tenth of real time (SimWorld.wait_sim).
INFRASTRUCTURE = (
    "lost the connection",
    "CommandException",
    "Command failed",
    "UDP receive",
    "the simulation loop is not advancing",
)


def is_infrastructure(reason: str | None) -> bool:
    return bool(reason) and any(k in reason for k in INFRASTRUCTURE)


def success_summary(trials: Sequence[Trial]) -> dict[str, Any]:
    """Rates per level, per pair and overall (with trial counts and Wilson intervals); also
    the overall rate without the trials that failed in the simulator's plumbing."""
    out: dict[str, Any] = {}
    for name, sel in (
        ("object", [t for t in trials if t.level == "object"]),
        ("part", [t for t in trials if t.level == "part"]),
        ("overall", list(trials)),
    ):
        out[name] = rep.rate(sum(t.success for t in sel), len(sel))
    pairs: dict[str, Any] = {}
    for t in trials:
        k = f"{t.object}/{t.part}" if t.part else t.object
        pairs.setdefault(k, []).append(t.success)
    out["pairs"] = {k: rep.rate(sum(v), len(v)) for k, v in pairs.items()}
    stages: dict[str, int] = {}
    for t in trials:
        if not t.success:
            stages[t.stage] = stages.get(t.stage, 0) + 1
    out["failed_at"] = stages
    infra = [t for t in trials if not t.success and is_infrastructure(t.reason)]
    out["infrastructure_failures"] = len(infra)
    clean = [t for t in trials if not (not t.success and is_infrastructure(t.reason))]
    out["overall_without_infrastructure"] = rep.rate(sum(t.success for t in clean), len(clean))
    return out


def unique_builds(builds: Sequence[dict]) -> list[dict]:
    """One entry per built scene. A kept scene reused by a later run (``cached``) still
    counts once, with the times measured when it was built (its ``bench.json``)."""
    out, seen = [], set()
    for b in builds:
        key = b.get("key") or json.dumps(b.get("seconds"), sort_keys=True)
        if key not in seen and b.get("seconds"):
            seen.add(key)
            out.append(b)
    return out


def latency_summary(trials: Sequence[Trial], builds: Sequence[dict]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    fresh = unique_builds(builds)
    for k in ("total", "features", "optimise"):
        out[f"build_{k}"] = rep.spread([b["seconds"][k] for b in fresh if k in b["seconds"]])
    for k in ("query", "grasp", "query_to_grasp", "plan", "preview", "execute"):
        out[k] = rep.spread([t.seconds[k] for t in trials if k in t.seconds])
    return out


def latency_rows(lat: dict[str, Any]) -> list[list[str]]:
    names = {
        "build_total": "build (total)",
        "build_features": "build: features",
        "build_optimise": "build: optimisation",
        "query": "segment (object [+ part] query)",
        "grasp": "grasp sampling",
        "query_to_grasp": "query-to-grasp",
        "plan": "plan (reach check, motion preview)",
        "preview": "motion preview (of the plan)",
        "execute": "execute (simulated)",
        "track_rate_hz": "track rate [Hz]",
    }
    rows = []
    for k, s in lat.items():
        if k == "track_rate_hz":
            v = "–" if not s["n"] else f"{s['median']:.1f} Hz [{s['p10']:.1f}–{s['p90']:.1f}]"
            rows.append([names[k], v, s["n"]])
            continue
        rows.append([names.get(k, k), rep.fmt_seconds(s), s["n"]])
    return rows


def trial_rows(trials: Sequence[Trial]) -> list[list[Any]]:
    rows = []
    for t in trials:
        iou = t.iou_part if t.part else t.iou_object
        rows.append(
            [
                t.seed,
                (f"{t.object}/{t.part}" if t.part else t.object)
                + (f" ({t.motion})" if t.motion else ""),
                "yes" if t.success else "no",
                "–" if iou is None else f"{iou:.2f}",
                t.n_grasps,
                "–" if t.grasp_index is None else t.grasp_index,
                "–" if t.lift_m is None else f"{100 * t.lift_m:.1f}",
                ", ".join(t.contacts) or "–",
                (t.reason or "")[:140],
            ]
        )
    return rows


TRIAL_HEAD = ["seed", "pair", "ok", "IoU", "grasps", "top", "lift cm", "contacts", "reason"]


def _rounded(iou: float | None) -> float | None:
    return None if iou is None else round(iou, 4)


def baseline_summary(rows: Sequence[dict]) -> dict[str, Any]:
    out = {}
    for lv in ("object", "part"):
        r = [x for x in rows if x["level"] == lv and x.get("points_iou") is not None]
        unscored = sum(x.get("gaussians_iou") is None for x in r)
        g = [0.0 if x["gaussians_iou"] is None else x["gaussians_iou"] for x in r]
        p = [x["points_iou"] for x in r]
        out[lv] = {
            "pairs": len(r),
            "gaussians_iou_mean": round(float(np.mean(g)), 4) if g else None,
            "points_iou_mean": round(float(np.mean(p)), 4) if p else None,
            "margin": round(float(np.mean(g) - np.mean(p)), 4) if g else None,
            # Pairs with no Gaussian labelled as the target count as IoU 0 for the Gaussians.
            "gaussians_unlabelled": unscored,
        }
    return out


def plot_iou(path: Path, seg_rows: Sequence[dict]) -> Path | None:
    """Mean 3-D IoU per pair over the seeds: Gaussians vs the point-based baseline."""
    scored = [r for r in seg_rows if r.get("points_iou") is not None]
    pairs = list(dict.fromkeys(r["pair"] for r in scored))
    if not pairs:
        return None

    def mean(pair: str, key: str) -> float:
        return float(np.mean([r[key] or 0.0 for r in scored if r["pair"] == pair]))

    n = {p: sum(r["pair"] == p for r in scored) for p in pairs}
    return rep.plot_paired_bars(
        path,
        [f"{p} (n={n[p]})" for p in pairs],
        {
            "Gaussians": [mean(p, "gaussians_iou") for p in pairs],
            "points (baseline)": [mean(p, "points_iou") for p in pairs],
        },
        "mean 3-D IoU of the queries vs ground truth",
        "IoU",
    )


def _print(text: str) -> None:
    print(text, flush=True)


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    torch.set_num_threads(args.threads)
    os.environ.setdefault("MUJOCO_GL", "egl")
    s = settings_from(args, default_seeds=3)
    config = app_config(s)
    load0 = rep.loadavg()
    trials: list[Trial] = []
    seg_rows: list[dict] = []
    builds: list[dict] = []
    # Trials are appended as they finish, so an interrupted run keeps what it measured.
    progress_log = rep.start_jsonl(args.report / "static-trials.jsonl")
    for seed in s.seeds:
        ss = prepare_seed(seed, s, config, _print)
        builds.append(ss.build)
        _print(f"seed {seed}: {ss.build.get('gaussians')} Gaussians, build {ss.build['seconds']}")
        for obj, part in s.pairs:
            t = run_trial(ss, obj, part, s, config)
            trials.append(t)
            rep.append_jsonl(progress_log, t.to_dict())
            _print(
                f"  {obj}{'/' + part if part else ''}: {'OK' if t.success else 'fail'} "
                f"[{t.stage}] {t.reason or ''} {t.seconds}"
            )
        if not args.no_baseline:
            seg_rows += segmentation_rows(ss, s.pairs, config, with_baseline=True)
    summary = success_summary(trials)
    lat = latency_summary(trials, builds)
    base = baseline_summary(seg_rows) if seg_rows else {}
    load1 = rep.loadavg()
    title = "Static grasping (franky-sim)"
    if s.ablation is not None:
        title += f", ablation {s.ablation}: {ABLATIONS[s.ablation][0]}"
    md = render_markdown(title, s, summary, lat, trials, seg_rows, base, load0, load1)
    args.report.mkdir(parents=True, exist_ok=True)
    rep.write_markdown(args.report / "static.md", md)
    groups = {"object": summary["object"], "part": summary["part"], "overall": summary["overall"]}
    groups.update(summary["pairs"])
    rep.plot_success_bars(
        args.report / "static_success.png", groups, "static grasp success", TARGETS
    )
    rep.plot_latency_boxes(
        args.report / "static_latency.png",
        {k: [t.seconds[k] for t in trials if k in t.seconds] for k in ("query", "grasp", "plan")}
        | {"build": [b["seconds"]["total"] for b in unique_builds(builds)]},
        "static: per-stage latency",
    )
    if seg_rows:
        plot_iou(args.report / "static_iou.png", seg_rows)
    _print(md)
    return {
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(s).items()},
        "load_start": load0,
        "load_end": load1,
        "success": summary,
        "latency": lat,
        "targets": {**TARGETS, "query_to_grasp_s": QUERY_TO_GRASP_TARGET_S},
        "builds": builds,
        "segmentation": seg_rows,
        "baseline": base,
        "trials": [t.to_dict() for t in trials],
        "report": str(args.report / "static.md"),
    }


def render_markdown(title, s, summary, lat, trials, seg_rows, base, load0, load1) -> str:
    parts = [f"# {title}\n"]
    parts.append(
        f"seeds {list(s.seeds)}, pairs {[o + ('/' + p if p else '') for o, p in s.pairs]}, "
        f"{s.scan_frames} wrist frames, {s.iterations} iterations, <= {s.max_gaussians} "
        f"Gaussians{', quick' if s.quick else ''}; load average {' '.join(load0)} -> "
        f"{' '.join(load1)} (2-core CPU unless stated)\n"
    )
    rows = []
    for k in ("object", "part", "overall"):
        tgt = TARGETS.get(k)
        r = summary[k]
        met = "–" if r["rate"] is None or tgt is None else ("yes" if r["rate"] >= tgt else "no")
        rows.append([k, rep.fmt_rate(r), f">= {100 * tgt:.0f} %" if tgt else "–", met])
    for k, r in summary["pairs"].items():
        rows.append([k, rep.fmt_rate(r), "", ""])
    parts.append("## Success\n")
    parts.append(rep.markdown_table(["level / pair", "success", "target", "met"], rows))
    if summary["failed_at"]:
        parts.append(f"\nfailures by stage: {summary['failed_at']}\n")
    if summary.get("infrastructure_failures"):
        parts.append(
            f"\n{summary['infrastructure_failures']} failure(s) were the simulated robot's "
            "plumbing (lost connection, gripper command failed); without those trials: "
            f"{rep.fmt_rate(summary['overall_without_infrastructure'])}\n"
        )
    parts.append("\n## Latency (median [p10–p90])\n")
    parts.append(
        "wall time of each engine verb; builds: one per arrangement, a kept scene reused from "
        "an earlier run counts with the time measured when it was built\n\n"
    )
    parts.append(rep.markdown_table(["stage", "seconds", "n"], latency_rows(lat)))
    q2g = lat.get("query_to_grasp", {})
    if q2g.get("n"):
        ok = q2g["median"] <= QUERY_TO_GRASP_TARGET_S
        parts.append(
            f"\nquery-to-grasp median {q2g['median']:.3f} s vs target "
            f"{QUERY_TO_GRASP_TARGET_S} s: {'met' if ok else 'NOT met'}\n"
        )
    if seg_rows:
        parts.append("\n## Segmentation IoU: Gaussians vs point-based baseline\n")
        parts.append(
            rep.markdown_table(
                ["seed", "pair", "Gaussians IoU", "points IoU", "Gaussians", "points"],
                [
                    [
                        r["seed"],
                        r["pair"],
                        "–" if r["gaussians_iou"] is None else r["gaussians_iou"],
                        r.get("points_iou", "–"),
                        r["gaussians"],
                        r.get("points", "–"),
                    ]
                    for r in seg_rows
                ],
            )
        )
        for lv, b in base.items():
            if b["pairs"]:
                parts.append(
                    f"\n{lv}: mean IoU Gaussians {b['gaussians_iou_mean']:.3f} vs points "
                    f"{b['points_iou_mean']:.3f} over {b['pairs']} pair(s): margin "
                    f"{b['margin']:+.3f}\n"
                )
    parts.append("\n## Trials\n")
    parts.append(rep.markdown_table(TRIAL_HEAD, trial_rows(trials)))
    return "".join(parts)
