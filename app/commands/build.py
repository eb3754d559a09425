"""``graspsplats build DATASET --out SCENE_DIR``: posed RGB-D frames -> Gaussian scene."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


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
    p.add_argument("--stride", type=int, default=1, help="use every n-th frame of the set")
    p.add_argument("--max-frames", type=int, default=None, help="use at most this many frames")
    p.add_argument(
        "--color",
        choices=("registered", "kinect-v1"),
        default="registered",
        help=(
            "how colour relates to depth in a 7-Scenes layout: registered (one K), or "
            "kinect-v1 (Microsoft 7-Scenes: a separate RGB camera, fx 525; depth is "
            "reprojected into it)"
        ),
    )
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


def progress_bar(stream=None):
    """A ProgressFn drawing ``stage [#####-----] done/total`` on one terminal line."""
    state = {"stage": None, "t": 0.0}

    def show(stage: str, done: int, total: int) -> None:
        out = stream or sys.stderr  # looked up per call: tests and redirects swap it
        now = time.perf_counter()
        if stage != state["stage"]:
            if state["stage"] is not None:
                out.write("\n")
            state["stage"], state["t0"] = stage, now
        elif done < total and now - state["t"] < 0.1:
            return  # keep terminal output cheap
        state["t"] = now
        width = 30
        filled = int(width * done / max(total, 1))
        bar = "#" * filled + "-" * (width - filled)
        out.write(f"\r{stage:>9} [{bar}] {done}/{total} {now - state['t0']:.1f}s")
        if done >= total:
            out.write("\n")
            state["stage"] = None
        out.flush()

    return show


def run(args: argparse.Namespace) -> int:
    # Cheap checks first, so a bad device fails before any data is read.
    from splat.build import build_scene, check_device, write_build
    from splat.config import SplatConfig

    check_device(args.device)
    config = SplatConfig.for_device(args.device).with_overrides(
        iterations=args.iterations,
        max_gaussians=args.max_gaussians,
        heldout_every=args.heldout_every,
        train_max_width=args.train_width,
    )
    from robot_io.importers import load_any

    bar = (lambda *a: None) if args.quiet else progress_bar()
    ds = load_any(
        args.dataset,
        stride=args.stride,
        max_frames=args.max_frames,
        color=args.color,
        progress=bar,
    )
    from splat.features import FeatureCache, FeatureConfig, default_cache_dir, make_feature_source

    kind = args.features
    if kind == "auto":
        kind = "sim" if any(f.labels is not None for f in ds.frames) else "none"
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
