"""``graspsplats dataset import|info``: convert RGB-D recordings to the GraspSplats format."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.dataset_args import add_dataset_selection, load_dataset_args
from app.terminal import progress_bar


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("dataset", help="import or inspect RGB-D data sets")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)

    imp = verbs.add_parser(
        "import",
        help="convert a 7-Scenes folder, an RGB-D frame or a data set into a data set folder",
    )
    imp.add_argument("src", type=Path, help="source folder (layout is detected)")
    imp.add_argument("dest", type=Path, help="data set folder to write")
    add_dataset_selection(imp)
    imp.add_argument(
        "--depth-scale", type=float, default=0.001, help="metres per stored depth unit (0.001)"
    )
    imp.add_argument("--color-format", choices=("png", "jpg"), default="png")
    imp.add_argument("--overwrite", action="store_true", help="replace an existing data set")
    imp.set_defaults(func=_import)

    info = verbs.add_parser("info", help="validate a data set (any supported layout), summarise it")
    info.add_argument("path", type=Path)
    add_dataset_selection(info)
    info.set_defaults(func=_info)
    return p


def _load(args: argparse.Namespace, path: Path):
    return load_dataset_args(args, path)


def _import(args: argparse.Namespace) -> int:
    from robot_io.dataset import check_destination, save_dataset  # cv2: not at parser build

    check_destination(args.dest, args.overwrite)  # fail before a long import, not after
    d = _load(args, args.src)
    meta = dict(d.meta)
    meta.setdefault("imported_from", str(args.src))
    out = save_dataset(
        d.frames,
        args.dest,
        depth_scale=args.depth_scale,
        meta=meta,
        overwrite=args.overwrite,
        color_format=args.color_format,
        progress=progress_bar,
    )
    print(f"wrote {len(d)} frames to {out}")
    return 0


def _info(args: argparse.Namespace) -> int:
    import numpy as np

    d = _load(args, args.path)
    print(f"{d.path}: {len(d)} frames, depth_scale {d.depth_scale:g} m/unit")
    for cam in d.cameras:
        frames = [f for f in d if f.camera == cam]
        f = frames[0]
        fx, fy, cx, cy = f.K[0, 0], f.K[1, 1], f.K[0, 2], f.K[1, 2]
        print(
            f"  camera {cam!r}: {len(frames)} frames, {f.width}x{f.height}, "
            f"fx {fx:.2f} fy {fy:.2f} cx {cx:.2f} cy {cy:.2f}"
        )
    valid = np.concatenate([f.depth[f.depth > 0][::97] for f in d])
    if valid.size:
        lo, med, hi = np.percentile(valid, [1, 50, 99])
        print(f"  depth [m]: 1% {lo:.3f}  median {med:.3f}  99% {hi:.3f}")
    t = np.array([f.T_world_cam[:3, 3] for f in d])
    path_len = float(np.linalg.norm(np.diff(t, axis=0), axis=1).sum()) if len(t) > 1 else 0.0
    print(f"  camera path length {path_len:.3f} m, stamps {d[0].stamp:.3f}..{d[-1].stamp:.3f} s")
    labelled = [f for f in d if f.labels is not None]
    if labelled:
        lab = labelled[0].labels
        print(f"  labels in {len(labelled)} frames: objects {list(lab.object_names[1:])}")
        print(f"    parts {list(lab.part_names[1:])}")
    if d.meta:
        print(f"  meta keys: {sorted(d.meta)}")
    return 0
