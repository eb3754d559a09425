"""grasp sampling: time vs points, Gaussian vs open3d normals, real clouds, built Gaussian scenes

Prints a table and returns the figures; pictures go to ``bench-results/grasp_*.png``.
``--scene SCENE`` (repeatable) runs ``propose_on_scene`` on built simulated scenes with the
ground-truth part labels per Gaussian as the selection, and checks the top grasps against
the scan's labelled frames (the true geometry,
``app.benches.eval.sim_check.closes_on_truth``).
Real data is read from ``<repo>/../shared/data`` (``GRASPSPLATS_SHARED_DATA`` overrides);
rows whose data is absent are skipped.
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path

import numpy as np

# Light modules only (numpy): scipy and the sampler (numba) are imported where they run, so
# that `graspsplats bench grasp --help` does not pay for them.
from app.benches.build import shared_data_root
from grasp.cloud import read_cloud, segment_plane
from grasp.config import GraspConfig
from grasp.draw import render_grasps
from grasp.normals import normals_from_centres
from grasp.synthetic import HANDLE, synthetic_mug
from grasp.types import GraspResult

# Measured: GPD 2.0 (the detector in the released code of Ji et al., CoRL 2024) on the mug
# crop, this kind of machine.
GPD_MUG_WALL_S = 6.35
GPD_MUG_GEOMETRIC_S = 0.49
MUG_CROP = (-0.012, -0.011, 0.692, 0.157, 0.146, 0.824)
TARGET_S = 0.1  # seconds of one propose_grasps call, the target the table quotes


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="fewer sizes and repeats")
    p.add_argument("--repeats", type=int, default=None, help="timed runs per row (median)")
    p.add_argument(
        "--sim",
        action="store_true",
        help="also check on simulated scans that the top grasps close on the asked GT part",
    )
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="scenes for --sim")
    p.add_argument("--sim-frames", type=int, default=12, help="wrist frames per --sim capture (12)")
    p.add_argument(
        "--sim-dataset",
        type=Path,
        nargs="+",
        default=None,
        help="labelled data set folder(s) to check instead of capturing (implies --sim)",
    )
    p.add_argument(
        "--scene",
        type=Path,
        action="append",
        default=None,
        metavar="SCENE",
        help="built simulated scene folder (repeatable); its report.json names the scan",
    )
    p.add_argument(
        "--scene-parts",
        nargs="+",
        default=["mug/handle", "screwdriver/handle", "pan/handle"],
        help="ground-truth parts asked on each --scene",
    )
    p.add_argument(
        "--scene-repeats", type=int, default=3, help="timed runs per --scene part (median)"
    )
    p.add_argument(
        "--images",
        type=Path,
        default=Path("bench-results"),
        help="folder for the PNGs (default %(default)s)",
    )


def _timed(fn, repeats: int):
    fn()  # warm caches (KD-tree code paths, open3d import)
    runs, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        runs.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    # CPU time too: on a shared 2-core machine the wall clock includes others' load.
    return out, statistics.median(runs), statistics.median(cpu)


def _independent_antipodal(grasps, pts: np.ndarray, friction_deg: float = 20.0) -> float:
    """Fraction of grasps whose contacts are antipodal by normals estimated afresh from the
    raw cloud (not the sampler's voxelised normals)."""
    from scipy.spatial import cKDTree

    if not grasps:
        return float("nan")
    tree = cKDTree(pts)
    idx = np.unique(
        np.concatenate(
            [np.concatenate(tree.query_ball_point(g.contacts, 0.01)) for g in grasps]
        ).astype(np.int64)
    )
    local_n = normals_from_centres(pts[idx], 0.01)
    lookup = cKDTree(pts[idx])
    ok = 0
    for g in grasps:
        d = g.contacts[0] - g.contacts[1]
        d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-6 else g.closing_axis
        cos = []
        for c in g.contacts:
            nb = lookup.query_ball_point(c, 0.003) or [lookup.query(c)[1]]
            n = local_n[nb]
            n = n * np.sign(n @ d)[:, None]
            m = n.mean(0)
            cos.append(abs(m @ d) / max(np.linalg.norm(m), 1e-12))
        ok += min(cos) >= np.cos(np.radians(friction_deg))
    return ok / len(grasps)


def _row(name, result, timing, pts, part, table, cfg, png: Path | None, up):
    from grasp.sampler import table_distances

    seconds, cpu_s = timing
    top = result.grasps[:10]
    row = {
        "case": name,
        "points": len(pts),
        "part_points": int(part.sum()),
        "grasps": len(result.grasps),
        "median_s": round(seconds, 4),
        "median_cpu_s": round(cpu_s, 4),
        "stages_s": {k: round(v, 4) for k, v in result.timings.items()},
        "counts": result.counts,
        "reason": result.reason,
    }
    if top:
        row["top10_antipodal"] = round(_independent_antipodal(top, pts), 3)
    if table is not None and result.grasps:
        T = np.stack([g.T_world_grasp for g in result.grasps])
        row["min_table_distance_m"] = round(float(table_distances(T, table, cfg).min()), 4)
    if png is not None:
        render_grasps(
            png,
            pts,
            result.grasps,
            part_mask=part,
            config=cfg.gripper,
            up=up,
            title=f"{name}: {len(result.grasps)} grasps",
        )
        row["image"] = str(png)
    return row


def _synthetic_rows(sizes, repeats):
    from scipy.spatial import cKDTree

    from grasp.sampler import propose_grasps

    rows = []
    for n in sizes:
        sc = synthetic_mug(n, seed=0, noise_m=0.0005)
        part = sc.labels == HANDLE
        cfg = GraspConfig()
        table = np.array([0.0, 0.0, 1.0, 0.0])
        cams = np.array([[0.4, 0.0, 0.4], [-0.3, 0.3, 0.4], [0.0, -0.4, 0.5]])
        for normals in ("gaussians", "open3d"):
            shape = (
                {"quats": sc.quats, "log_scales": sc.log_scales} if normals == "gaussians" else {}
            )
            fn = partial(
                propose_grasps,
                sc.points,
                part,
                camera_positions=cams,
                table_plane=table,
                config=cfg,
                **shape,
            )
            res, *sec = _timed(fn, repeats)
            row = _row(
                f"synthetic mug handle {n // 1000}k ({normals} normals)",
                res,
                sec,
                sc.points,
                part,
                table,
                cfg,
                None,
                (0, 0, 1),
            )
            handle = cKDTree(sc.points[part])
            if res.grasps:
                d = np.concatenate([handle.query(g.contacts)[0] for g in res.grasps[:10]])
                row["top10_contacts_on_handle"] = round(float(np.mean(d < 0.005)), 3)
            rows.append(row)
    return rows


@dataclass(frozen=True)
class RealCloudRun:
    """One real cloud's timed proposals: the table row, and what ``bench real`` checks beyond
    it (the last call's grasps against the cloud's table plane with its gripper config)."""

    row: dict
    result: GraspResult
    table_plane: np.ndarray
    config: GraspConfig


def gpd_mug_run(repeats: int, images: Path) -> RealCloudRun | None:
    """Grasps on the mug crop of the real GPD cloud (picture ``grasp_gpd_mug.png`` in
    ``images``), timed against GPD's own figures; None when the data is absent."""
    from grasp.sampler import propose_grasps

    path = shared_data_root() / "gpd_table_mug" / "table_mug.pcd"
    if not path.is_file():
        return None
    pts = read_cloud(path)
    plane, _ = segment_plane(pts, towards=np.zeros(3))
    height = pts @ plane[:3] + plane[3]
    c = np.array(MUG_CROP)
    part = np.all((pts >= c[:3]) & (pts <= c[3:]), 1) & (height > 0.005) & (height < 0.25)
    cfg = GraspConfig(up=tuple(plane[:3]))

    def fn():
        return propose_grasps(
            pts, part, camera_positions=np.zeros((1, 3)), table_plane=plane, config=cfg
        )

    res, *sec = _timed(fn, repeats)
    row = _row(
        "GPD table_mug crop (open3d normals)",
        res,
        sec,
        pts,
        part,
        plane,
        cfg,
        images / "grasp_gpd_mug.png",
        plane[:3],
    )
    row["vs_gpd_wall"] = f"{GPD_MUG_WALL_S / sec[0]:.1f}x faster than GPD's {GPD_MUG_WALL_S} s"
    row["vs_gpd_geometric"] = (
        f"{GPD_MUG_GEOMETRIC_S / sec[0]:.1f}x vs GPD's geometric part {GPD_MUG_GEOMETRIC_S} s"
    )
    return RealCloudRun(row, res, plane, cfg)


def graspnet_run(repeats: int, images: Path) -> RealCloudRun | None:
    """Grasps on every object of the GraspNet frame, back-projected (picture
    ``grasp_graspnet.png`` in ``images``); None when the data is absent."""
    from grasp.sampler import propose_grasps

    root = shared_data_root() / "graspnet_example"
    if not (root / "depth.png").is_file():
        return None
    import cv2
    from scipy.io import loadmat

    from robot_io.geometry import backproject

    meta = loadmat(str(root / "meta.mat"))
    K = np.asarray(meta["intrinsic_matrix"], dtype=np.float64)
    factor = float(np.asarray(meta["factor_depth"]).ravel()[0])
    depth = cv2.imread(str(root / "depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / factor
    mask = cv2.imread(str(root / "workspace_mask.png"), cv2.IMREAD_UNCHANGED)
    depth[depth > 1.5] = 0
    pts, uv = backproject(depth, K, stride=2)
    in_ws = mask[uv[:, 1], uv[:, 0]] > 0
    plane, _ = segment_plane(pts[in_ws], towards=np.zeros(3))
    height = pts @ plane[:3] + plane[3]
    part = in_ws & (height > 0.01)
    cfg = replace(GraspConfig(up=tuple(plane[:3])), num_samples=500)

    def fn():
        return propose_grasps(
            pts, part, camera_positions=np.zeros((1, 3)), table_plane=plane, config=cfg
        )

    res, *sec = _timed(fn, repeats)
    row = _row(
        "GraspNet frame, all objects (open3d normals, 500 samples)",
        res,
        sec,
        pts,
        part,
        plane,
        cfg,
        images / "grasp_graspnet.png",
        plane[:3],
    )
    return RealCloudRun(row, res, plane, cfg)


# The real clouds under shared_data_root(): data folder -> its run.
REAL_CLOUDS = (("gpd_table_mug", gpd_mug_run), ("graspnet_example", graspnet_run))


def _sim_section(args) -> dict:
    """Top-1 / top-5 close-on-part rates over simulated scans and the default parts."""
    import tempfile

    from app.benches.eval.sim_check import DEFAULT_PARTS, check_part, labelled_cloud
    from robot_io.dataset import load_dataset

    def checks_of(path: Path, name: str) -> list[dict]:
        cloud = labelled_cloud(load_dataset(path))
        return [{"scene": name, **check_part(cloud, part)} for part in DEFAULT_PARTS]

    rows: list[dict] = []
    if args.sim_dataset:
        for path in args.sim_dataset:
            rows += checks_of(path, str(path))
    else:
        from robot_io.scan import ScanConfig
        from robot_io.sim.session import capture_dataset
        from robot_io.sim.spec import random_spec

        with tempfile.TemporaryDirectory(prefix="grasp_sim_") as tmp:
            for seed in args.seeds:
                out = Path(tmp) / f"seed{seed}"
                capture_dataset(random_spec(seed), out, scan=ScanConfig(frames=args.sim_frames))
                rows += checks_of(out, f"seed {seed}")
    summary: dict[str, dict] = {}
    for part in DEFAULT_PARTS:
        rs = [r for r in rows if r["part"] == part and r["present"]]
        k = [ok for r in rs for ok in r["topk_ok"]]
        summary[part] = {
            "scenes": len(rs),
            "top1_ok": sum(r["top1_ok"] for r in rs),
            "top5_grasps": len(k),
            "top5_ok": sum(k),
        }
    return {"rows": rows, "summary": summary}


def _scene_dataset(scene_dir: Path) -> Path:
    """The labelled scan a scene was built from (``report.json``'s ``dataset``, or the
    ``scan`` folder beside it, as ``bench static`` keeps them)."""
    from splat.build import REPORT_NAME, read_build_report

    beside = scene_dir.parent / "scan"
    if not (scene_dir / REPORT_NAME).is_file() and (beside / "dataset.json").is_file():
        return beside
    report = read_build_report(scene_dir)
    if "dataset" not in report:
        raise ValueError(f"{scene_dir / REPORT_NAME}: no 'dataset' field names the scan")
    ds = Path(report["dataset"])
    for cand in (ds, scene_dir.parent / ds, scene_dir.parent / ds.name):
        if (cand / "dataset.json").is_file():
            return cand
    raise FileNotFoundError(f"{scene_dir}: its scan {ds} is not found")


def _scene_section(args) -> dict:
    """Per scene and part: grasps, top-1/top-5 on the true part, time; time vs Gaussians."""
    from app.benches.eval.sim_check import check_scene_part, labelled_cloud
    from robot_io.dataset import load_dataset
    from splat.ply import load_scene

    rows: list[dict] = []
    timing_rows: list[dict] = []
    warm = True
    for scene_dir in args.scene:
        scene = load_scene(scene_dir)
        ds = load_dataset(_scene_dataset(scene_dir))
        cloud = labelled_cloud(ds)
        cams = np.stack([f.T_world_cam[:3, 3] for f in ds])
        if warm:  # compiled kernels (rasteriser) load on the first call: not timed
            from grasp.scene_grasps import propose_on_scene

            propose_on_scene(scene, np.arange(min(50, len(scene))), camera_positions=cams)
            warm = False
        for part in args.scene_parts:
            r = check_scene_part(scene, cloud, part, cams, repeats=args.scene_repeats)
            rows.append({"scene": str(scene_dir), **r})
        if scene_dir == args.scene[0]:
            timing_rows = _scene_scaling(scene, cams, args.scene_parts[0], args.scene_repeats)
    summary: dict[str, dict] = {}
    for part in args.scene_parts:
        rs = [r for r in rows if r["part"] == part and r["present"]]
        k = [ok for r in rs for ok in r["topk_ok"]]
        summary[part] = {
            "scenes": len(rs),
            "with_grasps": sum(r["grasps"] > 0 for r in rs),
            "top1_antipodal": sum(bool(r["top1"] and r["top1"]["antipodal"]) for r in rs),
            "top1_ok": sum(r["top1_ok"] for r in rs),
            "top5_grasps": len(k),
            "top5_ok": sum(k),
        }
    return {
        "rows": rows,
        "summary": summary,
        "scaling": timing_rows,
        "loadavg": _loadavg(),
    }


def _loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().split(" ")[0]
    except OSError:
        return "?"


def _scene_scaling(scene, cams: np.ndarray, part: str, repeats: int) -> list[dict]:
    """Time of one part selection against the scene's size: random subsets of the other
    Gaussians, and the scene with every Gaussian doubled (jittered by 2 mm)."""
    import torch

    from grasp.scene_grasps import propose_on_scene
    from splat.ground_truth import scene_ground_truth

    gt = scene_ground_truth(scene)
    mask = gt.part_mask(part) if gt is not None else None
    if mask is None or not mask.any():
        return []
    rng = np.random.default_rng(0)
    n = len(scene)
    out = []
    for frac in (0.25, 0.5, 1.0, 2.0):
        if frac <= 1.0:
            others = np.flatnonzero(~mask)
            keep = np.sort(
                np.r_[np.flatnonzero(mask), rng.choice(others, int(len(others) * frac), False)]
            )
            sub = scene.subset(torch.from_numpy(keep))
            part_idx = np.flatnonzero(mask[keep])
        else:
            sub = scene.clone()
            jitter = torch.from_numpy(rng.normal(0, 0.002, (n, 3)).astype(np.float32))
            sub.set_params(
                {
                    k: torch.cat([v, v + jitter] if k == "means" else [v, v])
                    for k, v in sub.params().items()
                }
            )
            part_idx = np.r_[np.flatnonzero(mask), n + np.flatnonzero(mask)]
        plane = np.array([0.0, 0.0, 1.0, 0.0])

        def fn(sub=sub, part_idx=part_idx, plane=plane):
            return propose_on_scene(sub, part_idx, camera_positions=cams, table_plane=plane)

        res, wall, cpu = _timed(fn, repeats)
        out.append(
            {
                "gaussians": len(sub),
                "part_gaussians": len(part_idx),
                "grasps": len(res.grasps),
                "median_s": round(wall, 4),
                "median_cpu_s": round(cpu, 4),
                "stages_s": {k: round(v, 4) for k, v in res.timings.items()},
            }
        )
    return out


def _scene_label(path: str) -> str:
    """The scene folder's name, or its parent's where the folder is the plain ``scene`` that
    ``bench static`` keeps beside each seed's scan."""
    p = Path(path)
    return p.parent.name if p.name == "scene" and p.parent.name else p.name


def _print_scene(out: dict) -> None:
    print(
        "built Gaussian scenes: top grasps closing on the asked GT part, checked on the "
        f"scan's true geometry (target >= 90 %); load average {out['loadavg']}"
    )
    head = (
        f"{'scene':<28} {'part':<20} {'gauss':>5} {'surf':>5} {'grasps':>6} {'top1':>5} "
        f"{'top5':>5} {'anti':>4} {'ms':>6} {'cpu_ms':>6}  reason"
    )
    print(head)
    print("-" * len(head))
    for r in out["rows"]:
        if not r["present"]:
            print(f"{_scene_label(r['scene']):<28} {r['part']:<20} (not in this scene)")
            continue
        top5 = f"{sum(r['topk_ok'])}/{len(r['topk_ok'])}"
        anti = "-" if r["top1"] is None else ("yes" if r["top1"]["antipodal"] else "no")
        print(
            f"{_scene_label(r['scene']):<28} {r['part']:<20} {r['part_gaussians']:>5} "
            f"{r['surface_part_points']:>5} {r['grasps']:>6} {'ok' if r['top1_ok'] else '-':>5} "
            f"{top5:>5} {anti:>4} {r['median_s'] * 1000:>6.0f} "
            f"{r['median_cpu_s'] * 1000:>6.0f}  {r['reason'] or ''}"
        )
    print()
    print(f"{'part':<20} {'scenes':>6} {'w/ grasps':>9} {'antip.':>6} {'top1':>7} {'top5':>9}")
    for part, s in out["summary"].items():
        t1 = f"{s['top1_ok']}/{s['scenes']}"
        t5 = f"{s['top5_ok']}/{s['top5_grasps']}"
        print(
            f"{part:<20} {s['scenes']:>6} {s['with_grasps']:>9} {s['top1_antipodal']:>6} "
            f"{t1:>7} {t5:>9}"
        )
    if out["scaling"]:
        print()
        print("time vs scene size (first scene, first part; median wall / CPU ms)")
        print(f"{'gaussians':>9} {'part':>5} {'grasps':>6} {'ms':>7} {'cpu_ms':>7}  stages ms")
        for r in out["scaling"]:
            st = ", ".join(f"{k} {v * 1000:.0f}" for k, v in r["stages_s"].items() if k != "total")
            print(
                f"{r['gaussians']:>9} {r['part_gaussians']:>5} {r['grasps']:>6} "
                f"{r['median_s'] * 1000:>7.1f} {r['median_cpu_s'] * 1000:>7.1f}  {st}"
            )


def _print_sim(sim: dict) -> None:
    print("simulated scans: top grasps closing on the asked GT part (target >= 90 %)")
    head = f"{'part':<20} {'scenes':>6} {'top1':>9} {'top5':>11} {'median_s':>8}"
    print(head)
    print("-" * len(head))
    for part, s in sim["summary"].items():
        secs = [r["seconds"] for r in sim["rows"] if r["part"] == part and r["present"]]
        med = f"{statistics.median(secs):.3f}" if secs else "-"
        t1 = f"{s['top1_ok']}/{s['scenes']}"
        t5 = f"{s['top5_ok']}/{s['top5_grasps']}"
        print(f"{part:<20} {s['scenes']:>6} {t1:>9} {t5:>11} {med:>8}")
    for r in sim["rows"]:
        if r["present"] and not r["top1_ok"]:
            print(f"miss: {r['scene']} {r['part']}: {r.get('reason') or r['top1_part_fraction']}")


def run(args: argparse.Namespace) -> dict:
    if getattr(args, "scene", None):
        out = _scene_section(args)
        _print_scene(out)
        return {"scene": out}
    if getattr(args, "sim", False) or getattr(args, "sim_dataset", None):
        sim = _sim_section(args)
        _print_sim(sim)
        return {"sim": sim}
    quick = bool(getattr(args, "quick", False))
    repeats = args.repeats or (2 if quick else 5)
    sizes = (2000, 20000) if quick else (2000, 5000, 20000, 50000)
    images = Path(args.images)
    rows = _synthetic_rows(sizes, repeats)
    skipped = []
    for name, fn in REAL_CLOUDS:
        out = fn(repeats, images)
        if out is None:
            skipped.append(f"{name}: data absent under {shared_data_root()}")
        else:
            rows.append(out.row)
    _print_table(rows, skipped, repeats)
    return {
        "repeats": repeats,
        "config": {
            "num_samples": GraspConfig().num_samples,
            "orientations": GraspConfig().num_orientations,
            "placements": GraspConfig().num_placements,
        },
        "target_s": TARGET_S,
        "gpd_reference_s": {
            "mug_crop_wall": GPD_MUG_WALL_S,
            "mug_crop_geometric": GPD_MUG_GEOMETRIC_S,
        },
        "rows": rows,
        "skipped": skipped,
    }


def _print_table(rows, skipped, repeats) -> None:
    head = (
        f"{'case':<58} {'points':>7} {'part':>6} {'grasps':>6} {'ms':>7} "
        f"{'cpu_ms':>7} {'antip@10':>8} {'table_mm':>8}"
    )
    print(
        f"grasp sampling, median of {repeats} (ms = wall of one propose_grasps call, "
        f"cpu_ms = its process CPU time; target 100 ms)"
    )
    print(head)
    print("-" * len(head))
    for r in rows:
        tab = r.get("min_table_distance_m")
        anti = r.get("top10_antipodal")
        print(
            f"{r['case']:<58} {r['points']:>7} {r['part_points']:>6} {r['grasps']:>6} "
            f"{r['median_s'] * 1000:>7.1f} {r['median_cpu_s'] * 1000:>7.1f} "
            f"{'-' if anti is None else f'{anti:.2f}':>8} "
            f"{'-' if tab is None else f'{tab * 1000:.1f}':>8}"
        )
    for r in rows:
        if "vs_gpd_wall" in r:
            print(f"{r['case']}: {r['vs_gpd_wall']}; {r['vs_gpd_geometric']}")
    for s in skipped:
        print(f"skipped {s}")
