"""Open-vocabulary queries: 3-D / 2-D IoU of object and part selections, latency, ablations.

A simulated scan (``--dataset``, else seed 0 captured here: 30 arc frames plus two views of
the cabinet front, so that drawer/handle is observed and scored) is built with the sim-labels
feature source ("sim-labels (ground-truth names embedded by all-MiniLM-L6-v2)") for four
variants: λ_part = 0.5 (released code), λ_part = 2.0 (paper), without the part branch, and
λ_part = 0.5 without the feature lifting (``FeatureConfig.lift``: distilled latents only).
Built scenes are kept under ``--scenes`` and reused when their configuration matches.
Per object-part pair present in the ground truth: 3-D IoU against the per-Gaussian majority
labels and 2-D IoU of the rendered selection on the held-out views. Latency: text -> object
-> part selection on the main scene replicated to 100k Gaussians, text encodings cached.
Similarity floor: words absent from the scene (objects, and parts inside each present
object) must give empty selections, present ones must not; the median cosine of each
word's selection without the floor is reported, which is how
:data:`splat.query.MIN_SIMILARITY` was chosen.
Targets (issue 4): object IoU >= 0.85, part IoU >= 0.65, latency <= 50 ms.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

PAIRS = [
    ("mug", "handle"),
    ("screwdriver", "handle"),
    ("pan", "handle"),
    ("drawer", "handle"),
    ("block", "stud"),
    ("mug", "body"),
    ("pan", "head"),
    ("screwdriver", "shaft"),
    ("block", "body"),
    ("drawer", "front"),
]
MIN_PART_GAUSSIANS = 10  # pairs whose part has fewer labelled Gaussians are not scored
ABSENT_OBJECTS = ("teapot", "banana", "giraffe", "bicycle", "keyboard", "umbrella", "guitar",
                  "pillow", "hammer", "bottle")  # fmt: skip
ABSENT_PARTS = ("wheel", "zipper", "lens", "button")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="smaller builds (fewer iterations)")
    p.add_argument("--dataset", type=Path, default=None, help="labelled simulated data set")
    p.add_argument(
        "--scenes",
        type=Path,
        default=Path("bench-results/query-scenes"),
        help="where built scenes are kept and reused",
    )
    p.add_argument("--iterations", type=int, default=None, help="override the iterations")
    p.add_argument("--max-gaussians", type=int, default=None, help="override the budget")
    p.add_argument("--rebuild", action="store_true", help="ignore kept scenes")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument(
        "--before",
        action="store_true",
        help="also build the previous defaults (loss on the render grid, one init grid)",
    )


def _dataset(args) -> Path:
    if args.dataset is not None:
        return args.dataset
    path = args.scenes / "sim-seed0-30-front2"
    if not (path / "dataset.json").exists():
        from robot_io.scan import ScanConfig
        from robot_io.sim.session import capture_dataset
        from robot_io.sim.spec import random_spec

        scan = replace(ScanConfig(), frames=30, front_views=2)
        capture_dataset(random_spec(0), path, scan=scan, overwrite=True)
    return path


def _build(name: str, ds, splat_cfg, feat_cfg, args) -> tuple[Any, dict]:
    from splat.build import build_scene, write_build
    from splat.features import FeatureCache, default_cache_dir
    from splat.features.sim_labels import SimLabelFeatures
    from splat.ply import load_scene

    out = args.scenes / name
    want = {"config": asdict(splat_cfg), "features": asdict(feat_cfg), "dataset": str(ds.path)}
    from splat.build import REPORT_NAME, read_build_report
    from splat.config import renamed_fields

    if (out / REPORT_NAME).exists() and not args.rebuild:
        report = read_build_report(out)
        kept = report.get("bench_key") or {}
        if isinstance(kept.get("config"), dict):  # SplatConfig fields under their new names
            kept = {**kept, "config": renamed_fields(kept["config"])}
        if kept == json.loads(json.dumps(want)):
            return load_scene(out), report
    r = build_scene(
        ds.frames,
        splat_cfg,
        features=SimLabelFeatures(),
        feature_config=feat_cfg,
        feature_cache=FeatureCache(default_cache_dir(ds.path)),
    )
    r.report["bench_key"] = want
    write_build(out, r.scene, r.report)
    return load_scene(out), r.report


def _iou2d(scene, sel, frames, held, splat_cfg, level: str, truth_name: str):
    import torch
    import torch.nn.functional as F  # noqa: N812

    from splat.optimise import prepare_view
    from splat.query import render_selection

    inter = union = 0
    for i in held:
        f = frames[i]
        L = f.labels
        names = L.object_names if level == "object" else L.part_names
        if truth_name not in names:
            continue
        ids = L.object_ids if level == "object" else L.part_ids
        view = prepare_view(f, splat_cfg.train_max_width)
        gt = torch.from_numpy(ids == names.index(truth_name)).float()[None, None]
        gt = F.interpolate(gt, size=(view.height, view.width), mode="area")[0, 0] >= 0.5
        pred = render_selection(scene, sel, view, splat_cfg) >= 0.5
        inter += int((gt & pred).sum())
        union += int((gt | pred).sum())
    return inter / union if union else None


def _evaluate(scene, report, frames, splat_cfg, qcfg, *, part_head: bool = True) -> dict[str, Any]:
    """IoU rows per object–part pair. Without a part head the part query cannot run, so
    "part" is the best a part-less scene can do: the whole object."""
    from splat.ground_truth import scene_ground_truth, selection_iou
    from splat.query import SceneQuery

    gt = scene_ground_truth(scene)
    q = SceneQuery(scene, config=qcfg)
    held = report["frames"]["heldout"]
    rows = []
    for obj, part in PAIRS:
        pm, om = gt.part_mask(f"{obj}/{part}"), gt.object_mask(obj)
        if pm is None or om is None or int(pm.sum()) < MIN_PART_GAUSSIANS:
            continue
        so = q.object(obj, instance=0)
        sp = q.part(part, so) if part_head else so
        rows.append(
            {
                "pair": f"{obj}/{part}",
                "object_iou": selection_iou(so, om, gt.known),
                "part_iou": selection_iou(sp, pm, gt.known),
                "object_count": len(so),
                "object_truth": int(om.sum()),
                "part_count": len(sp),
                "part_truth": int(pm.sum()),
                "object_iou_2d": _iou2d(scene, so, frames, held, splat_cfg, "object", obj),
                "part_iou_2d": _iou2d(scene, sp, frames, held, splat_cfg, "part", f"{obj}/{part}"),
                "reason": (sp.reason or so.reason)
                if part_head
                else "no part head: part = whole object",
            }
        )
    return {"pairs": rows, **_means(rows)}


def _means(rows) -> dict[str, Any]:
    out = {}
    for k in ("object_iou", "part_iou", "object_iou_2d", "part_iou_2d"):
        vals = [r[k] for r in rows if r[k] is not None]
        out[f"mean_{k}"] = statistics.fmean(vals) if vals else None
    return out


def _floor(scene, qcfg) -> dict[str, Any]:
    """Absent vs present words with the default floor and without one (counts, cosines)."""
    from splat.ground_truth import scene_ground_truth
    from splat.query import SceneQuery

    gt = scene_ground_truth(scene)
    q = SceneQuery(scene, config=qcfg)
    loose = SceneQuery(scene, config=replace(qcfg, min_similarity=-1.0, part_min_similarity=-1.0))
    present = [o for o in gt.object_names if o not in ("table", "robot")]
    rows = []

    def row(text, level, present_, sel, free, obj=None):
        rows.append(
            {
                "text": text if obj is None else f"{obj}/{text}",
                "level": level,
                "present": present_,
                "count": len(sel),
                "count_without_floor": len(free),
                "similarity": free.info.get("similarity"),
                "reason": sel.reason,
            }
        )

    for w in (*ABSENT_OBJECTS, *present):
        row(w, "object", w in present, q.object(w, instance=0), loose.object(w, instance=0))
    parts = {p.partition("/")[::2] for p in gt.part_names}
    for obj in present:
        so = q.object(obj, instance=0)
        for w in (*ABSENT_PARTS, *sorted(p for o, p in parts if o == obj)):
            row(w, "part", (obj, w) in parts, q.part(w, so), loose.part(w, so), obj)
    ok = [(r["count"] == 0) != r["present"] for r in rows]
    return {"floors": q.floors, "rows": rows, "correct": sum(ok), "words": len(rows)}


def _latency(scene, qcfg, n: int = 100_000, repeats: int = 20) -> dict[str, Any]:
    import torch

    from splat.query import SceneQuery

    reps = -(-n // len(scene))
    idx = torch.arange(len(scene)).repeat(reps)[:n]
    big = scene.subset(idx)
    gen = torch.Generator().manual_seed(0)
    big.means = big.means + torch.randn(big.means.shape, generator=gen) * 0.002
    big.latents = big.latents + torch.randn(big.latents.shape, generator=gen) * 0.01
    q = SceneQuery(big, config=qcfg)
    q.texts("mug", []), q.texts("handle", [])  # encodings cached, as in the UI
    q.spacing()
    t0 = time.perf_counter()
    q.object("mug", instance=0)  # the first query decodes every Gaussian (cached until they change)
    first_ms = (time.perf_counter() - t0) * 1000
    times, obj_t, part_t, counts = [], [], [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        so = q.object("mug", instance=0)
        sp = q.part("handle", so)
        times.append(time.perf_counter() - t0)
        obj_t.append(so.seconds)
        part_t.append(sp.seconds)
        counts = (len(so), len(sp))
    return {
        "gaussians": len(big),
        "repeats": repeats,
        "text_to_part_ms_median": statistics.median(times) * 1000,
        "object_ms_median": statistics.median(obj_t) * 1000,
        "part_ms_median": statistics.median(part_t) * 1000,
        "counts": counts,
        "first_object_query_ms": first_ms,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from robot_io.dataset import load_dataset
    from splat.config import SplatConfig
    from splat.features import FeatureConfig
    from splat.query import QueryConfig

    torch.set_num_threads(args.threads)
    args.scenes.mkdir(parents=True, exist_ok=True)
    ds = load_dataset(_dataset(args))
    base = SplatConfig(iterations=300, max_gaussians=10_000) if args.quick else SplatConfig()
    base = base.with_overrides(iterations=args.iterations, max_gaussians=args.max_gaussians)
    variants = [
        ("λ=0.5 (released)", base, FeatureConfig(lambda_part=0.5)),
        ("λ=2.0 (paper)", base, FeatureConfig(lambda_part=2.0)),
        ("no part branch", base, FeatureConfig(part_branch=False)),
        ("λ=0.5, no lift", base, FeatureConfig(lambda_part=0.5, lift=False)),
    ]
    if args.before:
        old = replace(base, init_object_voxel_ratio=1.0)
        variants.append(("before (render grid)", old, FeatureConfig(loss_grid="render")))
    qcfg = QueryConfig()
    rows, main_scene = [], None
    for i, (name, scfg, fcfg) in enumerate(variants):
        key = f"{'quick' if args.quick else 'full'}-{i}"
        t0 = time.perf_counter()
        scene, report = _build(key, ds, scfg, fcfg, args)
        t_build = time.perf_counter() - t0
        ev = _evaluate(scene, report, ds.frames, scfg, qcfg, part_head=fcfg.part_branch)
        rows.append(
            {
                "variant": name,
                "gaussians": len(scene),
                "iterations": scfg.iterations,
                "loss_grid": fcfg.loss_grid,
                "init_object_voxel_ratio": scfg.init_object_voxel_ratio,
                "build_s": report["seconds"]["total"],
                "features_s": report["seconds"]["features"],
                "lift_s": report["seconds"].get("lift", 0.0),
                "lift": fcfg.lift,
                "wall_s": t_build,
                "psnr_db": report["heldout"]["psnr"],
                **ev,
            }
        )
        if i == 0:
            main_scene = scene
    lat = _latency(main_scene, qcfg)
    floor = _floor(main_scene, qcfg)
    _print(rows, lat, floor)
    return {
        "quick": args.quick,
        "feature_source": "sim-labels (ground-truth names embedded by all-MiniLM-L6-v2)",
        "query_config": asdict(qcfg),
        "splat_config": asdict(base),
        "variants": rows,
        "latency": lat,
        "floor": floor,
        "dataset": str(ds.path),
        "targets": {"object_iou": 0.85, "part_iou": 0.65, "latency_ms": 50},
    }


def _f(v, fmt="{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


def _print(rows, lat, floor) -> None:
    print("feature source: sim-labels (ground-truth names embedded by all-MiniLM-L6-v2)")
    print(
        f"{'variant':>18} {'pair':>20} {'obj IoU':>7} {'part IoU':>8} {'obj 2D':>6} "
        f"{'part 2D':>7} {'obj n/gt':>9} {'part n/gt':>9}"
    )
    for r in rows:
        for p in r["pairs"]:
            print(
                f"{r['variant']:>18} {p['pair']:>20} {_f(p['object_iou']):>7} "
                f"{_f(p['part_iou']):>8} {_f(p['object_iou_2d']):>6} {_f(p['part_iou_2d']):>7} "
                f"{p['object_count']:>4}/{p['object_truth']:<4} "
                f"{p['part_count']:>4}/{p['part_truth']:<4}"
            )
        print(
            f"{r['variant']:>18} {'MEAN':>20} {_f(r['mean_object_iou']):>7} "
            f"{_f(r['mean_part_iou']):>8} {_f(r['mean_object_iou_2d']):>6} "
            f"{_f(r['mean_part_iou_2d']):>7}   ({r['gaussians']} Gaussians, "
            f"{r['iterations']} it, build {r['build_s']:.0f} s, PSNR {_f(r['psnr_db'], '{:.1f}')})"
        )
    print(
        f"latency text->object->part, {lat['gaussians']} Gaussians, text cached: "
        f"median {lat['text_to_part_ms_median']:.1f} ms (object {lat['object_ms_median']:.1f}, "
        f"part {lat['part_ms_median']:.1f}); targets: object IoU >= 0.85, part IoU >= 0.65, "
        "<= 50 ms"
    )
    fl = floor["floors"]
    print(
        f"similarity floor (object {fl['object']:.2f}, part {fl['part']:.2f}): "
        f"{floor['correct']}/{floor['words']} words right (absent -> empty, present -> not)"
    )
    for r in floor["rows"]:
        if (r["count"] == 0) == r["present"] or not r["present"]:
            print(
                f"  {'present' if r['present'] else 'absent':>7} {r['level']:>6} "
                f"{r['text']:>22}: {r['count']:>4} selected ({r['count_without_floor']} without "
                f"the floor), median cosine {_f(r['similarity'], '{:.2f}')}"
            )
