"""``graspsplats query SCENE --object TEXT [--part TEXT]``: open-vocabulary selection."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from app.dataset_args import finite_float, int_at_least


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "query",
        help="select an object (and a part of it) in a built scene by text",
        description=(
            "Decode every Gaussian's features, compare them with the object text against "
            "negatives, keep the confident ones and drop outliers; the part is searched "
            "among the object's Gaussians only. When the object text matches several "
            "separate instances (two mugs), all are listed and none is selected unless "
            "--instance K picks one (0 = the best ranked). Without --object, lists the "
            "geometric object proposals (no language model)."
        ),
    )
    p.add_argument("scene", type=Path, help="scene folder written by graspsplats build")
    p.add_argument("--object", default=None, help='object text, e.g. "mug"')
    p.add_argument("--part", default=None, help='part text, e.g. "handle"')
    p.add_argument("--negatives", nargs="*", default=[], help="extra negative texts")
    p.add_argument(
        "--threshold",
        type=finite_float(0.0, 1.0, hi_open=True),
        default=None,
        help="τ for object and part",
    )
    p.add_argument(
        "--temperature",
        type=finite_float(0.0, lo_open=True),
        default=None,
        help="softmax temperature",
    )
    p.add_argument(
        "--min-similarity",
        type=finite_float(-1.0, 1.0),
        default=None,
        help="absolute cosine floor to the object/part text (default: the feature backend's "
        "measured value; -1 turns it off)",
    )
    p.add_argument(
        "--instance",
        type=int_at_least(0),
        default=None,
        metavar="K",
        help="when the object matches several instances, select the K-th of the listed ones "
        "(the part is then searched in it)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)
    return p


def _summary(sel: Any, gt: Any, truth_name: str | None, is_part: bool) -> dict[str, Any]:
    from splat.ground_truth import selection_iou

    out: dict[str, Any] = {"text": sel.text, "count": len(sel), "seconds": round(sel.seconds, 4)}
    if len(sel):
        out["score_mean"] = round(float(sel.scores.mean()), 4)
    if sel.info.get("similarity") is not None:
        out["similarity"] = round(float(sel.info["similarity"]), 4)
    if not is_part:  # every instance the object text matched; which one is selected
        out["instances"] = [i.summary() for i in sel.instances]
        out["instance"] = sel.info.get("instance")
    if sel.reason:
        out["reason"] = sel.reason
    if sel.info.get("stage"):  # an empty answer: the stage that dropped all, the value to try
        out["stage"] = sel.info["stage"]
        tip = sel.info.get("suggestion")
        out["suggestion"] = None if tip is None else tip.to_dict()
    if gt is not None and truth_name is not None:
        truth = gt.part_mask(truth_name) if is_part else gt.object_mask(truth_name)
        if truth is not None:
            iou = selection_iou(sel, truth, gt.known)
            if iou is not None:  # None: neither the selection nor the truth has a Gaussian
                out["iou"] = round(iou, 4)
            out["truth"] = truth_name
    return out


def run(args: argparse.Namespace) -> int:
    from splat.ground_truth import scene_ground_truth
    from splat.ply import load_scene
    from splat.proposals import propose_objects
    from splat.query import QueryConfig, SceneQuery

    scene = load_scene(args.scene)
    gt = scene_ground_truth(scene)
    result: dict[str, Any] = {"scene": str(args.scene), "gaussians": len(scene)}
    if args.object is None:
        if args.part is not None:
            raise ValueError("query: --part needs --object (a part is searched in an object)")
        if args.instance is not None:
            raise ValueError("query: --instance needs --object (it picks one of its instances)")
        props = propose_objects(scene)
        result["proposals"] = [
            {"count": len(s), **s.info, "seconds": round(s.seconds, 4)} for s in props
        ]
        if not props:
            result["reason"] = "no cluster of Gaussians stands on a support plane"
    else:
        kw: dict[str, Any] = {}
        if args.threshold is not None:
            kw.update(object_threshold=args.threshold, part_threshold=args.threshold)
        if args.temperature is not None:
            kw["temperature"] = args.temperature
        if args.min_similarity is not None:
            kw.update(min_similarity=args.min_similarity, part_min_similarity=args.min_similarity)
        t0 = time.perf_counter()
        q = SceneQuery(scene, config=QueryConfig(**kw))
        result["load_text_model_s"] = round(time.perf_counter() - t0, 3)
        q.texts(args.object, args.negatives)  # encode once: the timings are the query's
        obj = q.object(args.object, args.negatives, args.instance)
        name = " ".join(args.object.split())
        result["object"] = _summary(obj, gt, name, False)
        if obj.ambiguous:
            result["reason"] = f"{obj.reason} with --instance K (0..{len(obj.instances) - 1})"
        elif args.part is not None:
            q.texts(args.part, args.negatives)
            part = q.part(args.part, obj, args.negatives)
            result["part"] = _summary(part, gt, f"{name}/{' '.join(args.part.split())}", True)
            if part.reason:
                result["reason"] = part.reason
        if obj.reason and not obj.ambiguous:
            result["reason"] = obj.reason
    if args.json:
        print(json.dumps(result))
    else:
        for key in ("object", "part"):
            if key in result:
                r = result[key]
                iou = f", IoU {r['iou']:.3f} vs {r['truth']}" if "iou" in r else ""
                print(
                    f"{key} {r['text']!r}: {r['count']} Gaussians in "
                    f"{r['seconds'] * 1000:.1f} ms{iou}"
                )
        obj_out = result.get("object", {})
        instances = obj_out.get("instances", [])
        for i, inst in enumerate(instances if len(instances) > 1 else []):
            mark = " (selected)" if obj_out.get("instance") == i else ""
            print(
                f"instance {i}: {inst['count']} Gaussians at {inst['centroid_m']}, "
                f"similarity {inst['similarity']:.3f}{mark}"
            )
        for i, pr in enumerate(result.get("proposals", [])):
            print(f"proposal {i}: {pr['count']} Gaussians at {pr['centroid_m']}")
        if "reason" in result:
            print(f"note: {result['reason']}", file=sys.stderr)
    return 0
