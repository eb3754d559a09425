"""``graspsplats build DATASET --out SCENE_DIR``: posed RGB-D frames -> Gaussian scene."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from app.dataset_args import add_dataset_selection, load_dataset_args
from app.terminal import terminal_progress


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "build",
        help="build a Gaussian scene from a data set (writes scene.ply, scene.json, report.json)",
        description=(
            "Initialise Gaussians from depth, optimise them against colour and depth, "
            "evaluate on held-out frames and write the scene. Every k-th frame "
            "(--heldout-every) is held out and never trained on."
        ),
    )
    p.add_argument("dataset", type=Path, help="data set folder (GraspSplats, 7-Scenes, ...)")
    p.add_argument("--out", type=Path, required=True, help="scene folder to write")
    p.add_argument("--iterations", type=int, default=None, help="optimisation steps")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--max-gaussians", type=int, default=None, help="Gaussian budget")
    p.add_argument(
        "--heldout-every", type=int, default=None, help="hold out every k-th frame; 0 = none"
    )
    p.add_argument("--train-width", type=int, default=None, help="training image width [px]")
    add_dataset_selection(p)
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument(
        "--features",
        choices=("auto", "sim", "maskclip", "none"),
        default="auto",
        help="reference features to distil: sim = sim-labels (ground-truth names embedded by "
        "all-MiniLM-L6-v2), maskclip = MaskCLIP + SAM masks (real data, local weights), none; "
        "auto (default) = sim when the data set has simulator labels, else none",
    )
    p.add_argument("--lambda-part", type=float, default=None, help="part loss weight λ")
    p.add_argument("--clip-weights", default=None, help="CLIP weights folder (maskclip)")
    p.add_argument("--sam-checkpoint", default=None, help="MobileSAM checkpoint (maskclip)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    # Cheap checks first, so a bad device or --out fails before any data is read.
    from splat.build import build_scene, check_build_out, check_device, write_build
    from splat.config import SplatConfig

    check_device(args.device)
    check_build_out(args.out)
    config = SplatConfig.for_device(args.device).with_overrides(
        iterations=args.iterations,
        max_gaussians=args.max_gaussians,
        heldout_every=args.heldout_every,
        train_max_width=args.train_width,
    )
    bar = (lambda *a: None) if args.quiet else terminal_progress()
    ds = load_dataset_args(args, args.dataset, progress=bar)
    from splat.features import (
        FeatureCache,
        FeatureConfig,
        default_cache_dir,
        make_feature_source,
        resolve_backend,
    )

    kind = resolve_backend(args.features, ds.frames)
    options = {}
    if kind == "maskclip":
        options = {"weights": args.clip_weights, "mask_checkpoint": args.sam_checkpoint}
    source = make_feature_source(kind, **options)
    fcfg = FeatureConfig()
    if args.lambda_part is not None:
        fcfg = FeatureConfig(lambda_part=args.lambda_part)
    result = build_scene(
        ds.frames,
        config,
        device=args.device,
        seed=args.seed,
        progress=bar,
        features=source,
        feature_config=fcfg,
        feature_cache=FeatureCache(default_cache_dir(getattr(ds, "path", None))),
    )
    result.report["dataset"] = str(args.dataset)
    spec = (getattr(ds, "meta", None) or {}).get("scene")
    if isinstance(spec, dict):  # a simulated scan: the world it shows, for execute/serve
        result.scene.metadata["sim_spec"] = {k: v for k, v in spec.items() if k != "ground_truth"}
    write_build(args.out, result.scene, result.report)
    r = result.report
    h = r["heldout"]
    quality = (
        f"held-out PSNR {h['psnr']:.2f} dB, "
        f"median depth error {h['depth_median_abs_m'] * 1000:.1f} mm"
        f" on {h['views']} view(s)"
        if h["views"]
        else "no held-out views (--heldout-every 0)"
    )
    print(
        f"{r['gaussians']} Gaussians, {r['iterations']} iterations "
        f"in {r['seconds']['total']:.1f} s "
        f"({r['device']}, {r['backend']}); features: "
        f"{r['features']['name'] if r['features'] else 'none'}; {quality}; wrote {args.out}",
        file=sys.stderr,
    )
    return 0
