"""Rasteriser speed: forward and forward+backward ms per resolution, Gaussian count and backend.

The scene is what a scan produces: Gaussians on a wall, a table and a few objects 1-2 m in
front of the camera, scaled to their nearest-neighbour spacing, so most are visible and
neighbours overlap moderately. Timings are medians over ``--repeats`` after one warm-up.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

# torch, scipy and the rasteriser are imported where they run, so that
# `graspsplats bench raster --help` does not pay for them (~3 s of CPU).

DEFAULT_SIZES = "160x120,320x240,640x480"
DEFAULT_GAUSSIANS = "20000,100000"
QUICK_SIZES = "160x120,128x96,96x72"  # the target row and the optimiser's training sizes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", default=DEFAULT_SIZES, help="WxH list, comma separated")
    parser.add_argument("--gaussians", default=DEFAULT_GAUSSIANS, help="N list, comma separated")
    parser.add_argument("--repeats", type=int, default=7, help="timed runs per row (median)")
    parser.add_argument(
        "--backend",
        default="numba,torch,gsplat",
        help="backends to time, comma separated (numba, torch, gsplat)",
    )
    parser.add_argument("--features", type=int, default=0, help="feature channels D (0 = none)")
    parser.add_argument(
        "--background",
        action="store_true",
        help="render over a grey background that takes gradients, as the optimiser does",
    )
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument(
        "--quick",
        action="store_true",
        help=f"{QUICK_SIZES} and 20k only, 3 repeats (a smoke run)",
    )
    parser.add_argument("--seed", type=int, default=0)


def make_scene(n: int, width: int, height: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Gaussians on a wall (z = 2 m), a table top and three spheres, in the camera frame."""
    import torch
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    fx = 0.96 * width  # a RealSense D435 colour camera's field of view
    half_w = 0.5 * width / fx
    half_h = 0.5 * height / fx
    surfaces = []
    # wall: the frustum's cross-section at z = 2
    surfaces.append(("wall", 4 * half_w * half_h * 4.0))
    # table: the plane y = 0.35 (below the optical axis) from z = 1 to 2, frustum-wide
    surfaces.append(("table", 2 * half_w * 1.5 * 1.0))
    spheres = [((-0.2, 0.1, 1.3), 0.18), ((0.15, 0.15, 1.5), 0.2), ((0.05, -0.15, 1.7), 0.15)]
    for i, (_, r) in enumerate(spheres):
        surfaces.append((f"sphere{i}", 4 * math.pi * r * r))
    areas = np.array([a for _, a in surfaces])
    counts = rng.multinomial(n, areas / areas.sum())
    pts = []
    for (name, _), k in zip(surfaces, counts, strict=True):
        if name == "wall":
            p = np.stack(
                [
                    rng.uniform(-2 * half_w, 2 * half_w, k),
                    rng.uniform(-2 * half_h, 2 * half_h, k),
                    np.full(k, 2.0),
                ],
                -1,
            )
        elif name == "table":
            z = rng.uniform(1.0, 2.0, k)
            p = np.stack([rng.uniform(-half_w, half_w, k) * z, np.full(k, 0.35), z], -1)
        else:
            c, r = spheres[int(name[-1])]
            d = rng.normal(size=(k, 3))
            p = np.asarray(c) + r * d / np.linalg.norm(d, axis=1, keepdims=True)
        pts.append(p)
    means = np.concatenate(pts).astype(np.float32)
    dist, _ = cKDTree(means).query(means, k=4)
    spacing = dist[:, 1:].mean(axis=1).clip(min=1e-4)
    log_scales = np.log(spacing[:, None] * rng.uniform(0.5, 1.0, (n, 3)))
    quats = rng.normal(size=(n, 4))
    t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float32))  # noqa: E731
    K = torch.tensor([[fx, 0, width / 2], [0, fx, height / 2], [0, 0, 1]], dtype=torch.float32)
    return {
        "means": t(means),
        "quats": t(quats),
        "log_scales": t(log_scales),
        "opacities": t(rng.uniform(0.4, 0.95, n)),
        "colors": t(rng.uniform(0, 1, (n, 3))),
        "K": K,
        "T_cam_world": torch.eye(4),
    }


def _time_backend(scene, width, height, backend, features, repeats, device, background=False):
    import torch

    from splat.raster import rasterize

    params = {
        k: v.to(device).requires_grad_(k not in ("K", "T_cam_world")) for k, v in scene.items()
    }
    bg = torch.full((3,), 0.5, device=device, requires_grad=True) if background else None
    feats = None
    if features:
        gen = torch.Generator().manual_seed(1)
        feats = torch.randn(len(scene["means"]), features, generator=gen).to(device)
        feats.requires_grad_()

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    def forward():
        return rasterize(
            params["means"],
            params["quats"],
            params["log_scales"],
            params["opacities"],
            params["colors"],
            params["K"],
            params["T_cam_world"],
            width,
            height,
            features=feats,
            backend=backend,
            background=bg,
        )

    def loss(out):
        total = out.rgb.sum() + out.depth.sum() + out.alpha.sum()
        return total + out.features.sum() if out.features is not None else total

    fwd, both, first = [], [], 0.0
    for i in range(repeats + 1):
        sync()
        t0 = time.perf_counter()
        out = forward()
        sync()
        t1 = time.perf_counter()
        out = forward()
        loss(out).backward()
        sync()
        t2 = time.perf_counter()
        if i:  # the first run warms allocators and caches (and loads/compiles numba's kernels)
            fwd.append(t1 - t0)
            both.append(t2 - t1)
        else:
            first = t2 - t0
        for v in (*params.values(), feats, bg):
            if v is not None:
                v.grad = None
    return {
        "forward_ms": 1e3 * statistics.median(fwd),
        "forward_backward_ms": 1e3 * statistics.median(both),
        "forward_backward_min_ms": 1e3 * min(both),
        "first_call_ms": 1e3 * first,
        "visible": int((out.radii[:, 0] > 0).sum()),
        "mean_alpha": float(out.alpha.detach().mean()),
    }


def run(args: argparse.Namespace) -> dict:
    import torch

    from splat.raster.gsplat_backend import gsplat_unavailable_reason
    from splat.raster.numba_backend import numba_unavailable_reason

    torch.set_num_threads(args.threads)
    sizes, ns, repeats = args.sizes, args.gaussians, args.repeats
    if args.quick:
        sizes, ns, repeats = QUICK_SIZES, "20000", 3
    sizes = [tuple(int(v) for v in s.lower().split("x")) for s in sizes.split(",")]
    ns = [int(n) for n in ns.split(",")]
    backends = [b.strip() for b in args.backend.split(",") if b.strip()]
    rows = []
    header = f"{'size':>9} {'N':>7} {'backend':>8} {'fwd ms':>9} {'fwd+bwd ms':>11}  notes"
    print(
        f"threads {args.threads}, features {args.features}, background {args.background}, "
        f"load average {_loadavg()}"
    )
    print(header)
    print("-" * len(header))
    for width, height in sizes:
        for n in ns:
            scene = make_scene(n, width, height, seed=args.seed)
            for backend in backends:
                device = torch.device("cuda" if backend == "gsplat" else "cpu")
                row = {"width": width, "height": height, "n": n, "backend": backend}
                reason = gsplat_unavailable_reason(device) if backend == "gsplat" else None
                if backend == "gsplat" and not torch.cuda.is_available():
                    reason = "unavailable (no CUDA)"
                if backend == "numba":
                    reason = numba_unavailable_reason()
                if reason is not None:
                    row["unavailable"] = reason
                    print(f"{width}x{height:<5} {n:>7} {backend:>8} {'-':>9} {'-':>11}  {reason}")
                else:
                    row.update(
                        _time_backend(
                            scene,
                            width,
                            height,
                            backend,
                            args.features,
                            repeats,
                            device,
                            args.background,
                        )
                    )
                    print(
                        f"{width}x{height:<5} {n:>7} {backend:>8} {row['forward_ms']:>9.1f} "
                        f"{row['forward_backward_ms']:>11.1f}  "
                        f"min {row['forward_backward_min_ms']:.1f}, "
                        f"first call {row['first_call_ms']:.0f} ms, visible {row['visible']}, "
                        f"mean alpha {row['mean_alpha']:.2f}"
                    )
                rows.append(row)
    return {
        "threads": args.threads,
        "features": args.features,
        "background": args.background,
        "repeats": repeats,
        "torch": torch.__version__,
        "loadavg": _loadavg(),
        "rows": rows,
    }


def _loadavg() -> str | None:
    try:
        with open("/proc/loadavg") as f:
            return " ".join(f.read().split()[:3])
    except OSError:
        return None
