"""Live tracking of a moved object in the simulator, and partial re-optimisation after it.

Scene: the simulated tabletop (toy block, mug, screwdriver) scanned through franky (wrist
sweep + the two fixed cameras); the scene is built with ``splat.build.build_scene`` at small
CPU settings, and the block is selected by ground truth (each Gaussian's majority label over
the labelled scan frames; the text query is another issue's). Motions, each applied smoothly
(smoothstep profile) over ``--duration`` simulated seconds at ``--rate`` camera frames per
second through ``SimWorld.perturb``:

- easy: translate 10 cm;
- medium: rotate 180° about the vertical;
- hard: translate 10 cm and rotate 90° while passing behind the mug (partial occlusion);
- drawer: a cabinet (its own scene, scanned and built separately) whose drawer is opened
  by ``--drawer-cm`` through ``SimWorld.set_drawer``; the drawer's Gaussians (parts
  drawer, front, handle by ground truth) are tracked as one rigid body; reported against
  the drawer body's pose, plus the error of the opening along the slide.

Tracking uses the fixed "left" camera (640x480); ``--cameras 2`` adds a row that stacks
"left" and "right". Reported: pose error over time against ``SimWorld.object_pose``, the
tracker's update rate (its own compute per step, not the simulator's render), lost-track
events, the final error, the last step's status ("end": "lost" when the tracker held the
pose and said so, e.g. behind the occluder; the issue counts an honest lost as an answer),
and the tracker's searches over turns at rest ("turns": applied / run). Then
(``--refine``, on after the easy motion) a second scan and held-out PSNR around the moved
object for: the stale scene, the tracked scene, the tracked scene after partial
re-optimisation, and a full rebuild from the second scan.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

import numpy as np

from robot_io.geometry import project_points
from robot_io.sim.motions import drawer_pose, motion_increments, occluder_xy, smoothstep

MOTIONS = ("easy", "medium", "hard", "drawer")
OBJECT = "block"
CABINET = "drawer"
DRAWER_PARTS = ("drawer/drawer", "drawer/front", "drawer/handle")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--motion", default="all", choices=(*MOTIONS, "all"), help="which motion")
    p.add_argument("--quick", action="store_true", help="shorter scans and builds")
    p.add_argument("--cameras", type=int, default=1, choices=(1, 2), help="also stack 2 cams")
    p.add_argument("--duration", type=float, default=3.0, help="motion length [sim s]")
    p.add_argument("--rate", type=float, default=15.0, help="camera frames per sim second")
    p.add_argument("--drawer-cm", type=float, default=12.0, help="drawer opening [cm]")
    p.add_argument(
        "--icp",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="refine each step against the live depth (off: tracks only)",
    )
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")


def scene_spec():
    from robot_io.sim.spec import ObjectSpec, SceneSpec

    return SceneSpec(
        name="track-bench",
        objects=(
            ObjectSpec("toy_block", OBJECT, xy_m=(0.52, -0.08), yaw_deg=20.0),
            ObjectSpec("mug", "mug", xy_m=(0.40, 0.18), yaw_deg=-40.0),
            ObjectSpec("screwdriver", "screwdriver", xy_m=(0.35, -0.20), yaw_deg=60.0),
        ),
    )


def drawer_spec():
    from robot_io.sim.spec import ObjectSpec, SceneSpec

    # The drawer faces +x, 30° off the left camera's view: the opening is seen obliquely.
    return SceneSpec(
        name="track-bench-drawer",
        objects=(ObjectSpec("cabinet", CABINET, xy_m=(0.62, 0.25), yaw_deg=0.0),),
    )


def label_mask(
    means: np.ndarray,  # [N,3] world
    frames: list,  # labelled Frames
    name: str | tuple[str, ...],
    tolerance_m: float = 0.015,
    parts: bool = False,
) -> np.ndarray:  # [N] bool
    """Gaussians whose centre, where visible (depth within ``tolerance_m``), is labelled
    ``name`` (an object, or with ``parts`` one of the part names) in most of the frames that
    see it (the ground-truth selection)."""
    means = np.asarray(means, np.float64)
    names = (name,) if isinstance(name, str) else tuple(name)
    votes_in = np.zeros(len(means), np.int32)
    votes_all = np.zeros(len(means), np.int32)
    for f in frames:
        lab = f.labels
        table = None if lab is None else (lab.part_names if parts else lab.object_names)
        if table is None or not any(n in table for n in names):
            continue
        ids = [table.index(n) for n in names if n in table]
        u, v, z, ok = project_points(means, f.K, f.T_world_cam, f.width, f.height)
        i = np.nonzero(ok)[0]
        d = f.depth[v[i], u[i]]
        i = i[(d > 0) & (np.abs(d - z[i]) < tolerance_m)]
        votes_all[i] += 1
        img = lab.part_ids if parts else lab.object_ids
        votes_in[i] += np.isin(img[v[i], u[i]], ids)
    return (votes_all > 0) & (2 * votes_in > votes_all)


def place_occluder(world, start_xy: np.ndarray, motion: str) -> None:
    """For "hard": stand the mug between the left camera and the block's end position,
    close enough to the block to hide part of it."""
    if motion != "hard":
        return
    T = np.eye(4)
    T[:2, 3] = occluder_xy(start_xy, world.config.fixed_cameras[0].eye_m[:2], motion)
    world.set_object_pose("mug", T)


def track_motion(
    world,
    scene,
    mask,
    motion: str,
    cameras: tuple[str, ...],
    config,
    *,
    duration_s: float,
    rate_hz: float,
    drawer_m: float = 0.12,
) -> dict[str, Any]:
    from app.tracking import TrackingSession
    from track.rigid import pose_error

    steps = max(2, round(duration_s * rate_hz))
    drawer = motion == "drawer"
    truth = (lambda: drawer_pose(world, CABINET)) if drawer else (lambda: world.object_pose(OBJECT))
    T0 = truth()
    axis = T0[:3, 0]
    frames = [world.render(c, labels=False) for c in cameras]
    session = TrackingSession(scene, mask, config, name=CABINET if drawer else OBJECT)
    t_start = time.perf_counter()
    sampled = session.start(frames)
    start_s = time.perf_counter() - t_start
    rows, secs, cpus, lost, resampled, renders, icp_used = [], [], [], [], 0, [], 0
    searches = []  # the session's searches over turns (ObjectTracker.settle), when any ran
    moves = smoothstep(steps) * drawer_m if drawer else motion_increments(motion, steps)
    for k, move in enumerate(moves):
        if drawer:
            world.set_drawer(CABINET, float(move))
        else:
            world.perturb(OBJECT, move)
        world.wait_sim(1.0 / rate_hz)
        t_r = time.perf_counter()
        frames = [world.render(c, labels=False) for c in cameras]
        renders.append(time.perf_counter() - t_r)
        T_true = truth()
        st = session.step(frames)
        icp_used += st.source in ("tracks+icp", "icp")
        secs.append(st.seconds)
        cpus.append(st.cpu_s)
        resampled += len(st.resampled)
        if st.status == "lost":
            lost.append({"step": k + 1, "reason": st.reason})
        T_est = st.T_total @ T0
        e_t, e_r = pose_error(T_est, T_true)
        extra = {}
        if drawer:
            # The truth from the drawer body the frames were rendered with (the slide
            # joint's reading can differ by the physics steps since).
            extra = {
                "opening_cm": round(float(axis @ (T_true[:3, 3] - T0[:3, 3])) * 100, 3),
                "opening_est_cm": round(float(axis @ (T_est[:3, 3] - T0[:3, 3])) * 100, 3),
            }
        if st.settle is not None:
            searches.append({"step": k + 1, **st.settle.summary()})
        rows.append(
            {
                **extra,
                "t_s": round((k + 1) / rate_hz, 3),
                "status": st.status,
                "points": st.points,
                "inliers": st.inliers,
                "err_cm": round(e_t * 100, 3),
                "err_deg": round(e_r, 3),
                "step_ms": round(st.seconds * 1000, 2),
            }
        )
    secs_sorted = sorted(secs)
    med = statistics.median(secs)
    final = rows[-1]
    with_render = [a + b for a, b in zip(secs, renders, strict=True)]
    out_extra = {}
    if drawer:
        out_extra["final_opening_cm"] = final["opening_cm"]
        out_extra["final_opening_err_cm"] = round(final["opening_est_cm"] - final["opening_cm"], 3)
    return {
        **out_extra,
        "rate_hz_with_render_median": round(1.0 / statistics.median(with_render), 1),
        "render_ms_median": round(statistics.median(renders) * 1000, 2),
        "icp_steps": icp_used,
        "motion": motion,
        "cameras": list(cameras),
        "steps": steps,
        "points_sampled": sampled,
        "start_s": round(start_s, 3),
        "rate_hz_median": round(1.0 / med, 1),
        "rate_hz_p90": round(1.0 / secs_sorted[int(0.9 * (len(secs) - 1))], 1),
        "step_cpu_ms_median": round(statistics.median(cpus) * 1000, 2),
        "lost_events": len(lost),
        "lost": lost,
        "searches": searches,
        "resamples": resampled,
        "final_status": final["status"],
        "final_err_cm": final["err_cm"],
        "final_err_deg": final["err_deg"],
        "max_err_cm": max(r["err_cm"] for r in rows),
        "max_err_deg": max(r["err_deg"] for r in rows),
        "timeline": rows,
        "_scene": scene,  # the tracked scene (popped by run, not written)
    }


def _target(motion: str) -> tuple[float, float]:
    return (2.0, 10.0) if motion == "hard" else (1.0, 5.0)


def _print_tracking(results: list[dict[str, Any]], load: str) -> None:
    print(f"\ntracking (load {load})")
    head = (
        f"{'motion':<7} {'cams':<11} {'steps':>5} {'pts':>5} {'Hz med':>7} {'Hz p90':>7} "
        f"{'+render':>7} {'cpu ms':>7} {'lost':>4} {'icp':>4} {'resamp':>6} {'final cm':>8} "
        f"{'final °':>7} "
        f"{'max cm':>7} {'max °':>6} {'target':>10} {'ok':>3} {'end':>4} {'turns':>5}"
    )
    print(head)
    print("-" * len(head))
    for r in results:
        cm, deg = _target(r["motion"])
        ok = r["final_err_cm"] <= cm and r["final_err_deg"] <= deg
        pts = sum(r["points_sampled"].values())
        found = r.get("searches", [])
        turns = f"{sum(x['accepted'] for x in found)}/{len(found)}"
        print(
            f"{r['motion']:<7} {'+'.join(r['cameras']):<11} {r['steps']:>5} {pts:>5} "
            f"{r['rate_hz_median']:>7.1f} {r['rate_hz_p90']:>7.1f} "
            f"{r['rate_hz_with_render_median']:>7.1f} "
            f"{r['step_cpu_ms_median']:>7.1f} {r['lost_events']:>4} {r['icp_steps']:>4} "
            f"{r['resamples']:>6} "
            f"{r['final_err_cm']:>8.2f} {r['final_err_deg']:>7.2f} {r['max_err_cm']:>7.2f} "
            f"{r['max_err_deg']:>6.2f} {f'{cm:g}cm/{deg:g}°':>10} {'yes' if ok else 'NO':>3} "
            f"{r.get('final_status', '?'):>4} {turns:>5}"
        )
    for r in results:
        if "final_opening_cm" in r:
            print(
                f"  drawer {'+'.join(r['cameras'])}: opened {r['final_opening_cm']:.2f} cm, "
                f"tracked opening off by {r['final_opening_err_cm']:+.2f} cm"
            )
    for r in results:
        line = "  ".join(
            f"{row['t_s']:.1f}s {row['err_cm']:.2f}cm/{row['err_deg']:.1f}°"
            for row in r["timeline"][:: max(1, len(r["timeline"]) // 6)]
        )
        print(f"  {r['motion']} {'+'.join(r['cameras'])}: {line}")


def _region_psnr(scene, frames, held, region_masks, config) -> float:
    import torch

    from splat.metrics import psnr
    from splat.optimise import prepare_view, render_view

    vals = []
    with torch.no_grad():
        for i, m in zip(held, region_masks, strict=True):
            view = prepare_view(frames[i], config.train_max_width, scene.device, pixel_mask=m)
            out = render_view(scene.params(), view, config)
            if view.pixel_mask is not None and bool(view.pixel_mask.any()):
                vals.append(psnr(out.rgb, view.rgb, view.pixel_mask))
    return float(np.mean(vals)) if vals else float("nan")


def refine_comparison(
    world, scene_before, scene_tracked, mask, T_total, splat_config, track_config, scan
) -> dict[str, Any]:
    """Held-out PSNR around the moved block: stale / tracked / refined / rebuilt."""
    import cv2

    from robot_io.sim.capture import capture_scan
    from splat.build import build_scene, split_heldout
    from track.refine import refine_after_move

    t0 = time.perf_counter()
    after = capture_scan(world, scan)
    scan_s = time.perf_counter() - t0
    train, held = split_heldout(len(after), splat_config.heldout_every)
    # Region: where the block is now or was (labels now, the stale scene's block before).
    from splat.render import render_object

    regions = []
    for i in held:
        f = after[i]
        now = f.labels.object_ids == f.labels.object_names.index(OBJECT)
        a, _ = render_object(scene_before, mask, f.K, f.T_world_cam, f.width, f.height, 0.25)
        r = now | (a > 0.5)
        r = cv2.dilate(r.astype(np.uint8), np.ones((13, 13), np.uint8)).astype(bool)
        regions.append(r)
    rows = {
        "stale (before move)": _region_psnr(scene_before, after, held, regions, splat_config),
        "tracked (rigid only)": _region_psnr(scene_tracked, after, held, regions, splat_config),
    }
    refined = scene_tracked.clone()
    rep = refine_after_move(
        refined, mask, T_total, after, track_config, splat_config, train_indices=train
    )
    rows["tracked + partial refine"] = _region_psnr(refined, after, held, regions, splat_config)
    t1 = time.perf_counter()
    rebuilt = build_scene(after, splat_config).scene
    rebuild_s = time.perf_counter() - t1
    rows["full rebuild"] = _region_psnr(rebuilt, after, held, regions, splat_config)
    return {
        "scan_s": round(scan_s, 2),
        "heldout_views": held,
        "psnr_db": {k: round(v, 2) for k, v in rows.items()},
        "seconds": {
            "tracked + partial refine": rep.seconds["total"],
            "full rebuild": round(rebuild_s, 2),
        },
        "refine": {
            "added": rep.added,
            "optimised": rep.optimised,
            "of": len(refined),
            "iterations": track_config.refine.iterations,
            "seconds": rep.seconds,
        },
    }


def _print_refine(r: dict[str, Any], load: str) -> None:
    print(
        f"\npartial re-optimisation after 'easy' (held-out views {r['heldout_views']}, load {load})"
    )
    head = f"{'scene':<26} {'PSNR near block [dB]':>21} {'seconds':>8}"
    print(head)
    print("-" * len(head))
    for k, v in r["psnr_db"].items():
        s = r["seconds"].get(k)
        print(f"{k:<26} {v:>21.2f} {'' if s is None else f'{s:.1f}':>8}")
    f = r["refine"]
    print(
        f"  refine: +{f['added']} Gaussians, {f['optimised']}/{f['of']} free, "
        f"{f['iterations']} iterations, {f['seconds']}"
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from robot_io.scan import ScanConfig
    from robot_io.sim.capture import capture_scan
    from robot_io.sim.world import SimWorld
    from splat.build import build_scene
    from splat.config import SplatConfig
    from track.config import IcpConfig, RefineConfig, TrackConfig

    torch.set_num_threads(args.threads)
    os.environ.setdefault("MUJOCO_GL", "egl")
    scan = ScanConfig(frames=8 if args.quick else 12)
    splat_config = SplatConfig(
        iterations=150 if args.quick else 300,
        max_gaussians=10000 if args.quick else 15000,
        # The budget goes to the table top, not to the floor and walls behind it.
        depth_max_m=1.4,
        heldout_every=4,
    )
    track_config = TrackConfig(
        max_cameras=0,  # each row names its cameras: all of them are tracked
        icp=IcpConfig(every=1 if args.icp else 0),
        refine=RefineConfig(iterations=100 if args.quick else 150),
    )
    motions = MOTIONS if args.motion == "all" else (args.motion,)
    camera_sets = [("left",)] + ([("left", "right")] if args.cameras == 2 else [])
    load0 = _loadavg().split()[:3]
    out: dict[str, Any] = {"load_start": load0, "tracking": [], "icp": bool(args.icp)}

    def scan_and_build(world, select):
        t0 = time.perf_counter()
        frames = capture_scan(world, scan)
        scan_s = time.perf_counter() - t0
        build = build_scene(frames, splat_config)
        mask = torch.from_numpy(select(build.scene.means.numpy(), frames))
        info = {
            "frames": len(frames),
            "scan_s": round(scan_s, 2),
            "build_s": build.report["seconds"]["total"],
            "gaussians": len(build.scene),
            "selected": int(mask.sum()),
            "heldout_psnr_db": build.report["heldout"]["psnr"],
            "how": "build_scene (depth init + optimise) on a franky scan; GT-label selection",
        }
        return build.scene, mask, info

    def track(world, scene0, mask, motion, cams):
        return track_motion(
            world,
            scene0.clone(),
            mask,
            motion,
            cams,
            track_config,
            duration_s=args.duration,
            rate_hz=args.rate,
            drawer_m=args.drawer_cm / 100,
        )

    block_motions = [m for m in motions if m != "drawer"]
    if block_motions:
        with SimWorld(scene_spec()) as world:
            scene0, mask, out["scene"] = scan_and_build(
                world, lambda means, frames: label_mask(means, frames, OBJECT)
            )
            T_home = world.object_pose(OBJECT)
            mug_home = world.object_pose("mug")
            easy_state = None
            for motion in block_motions:
                for cams in camera_sets:
                    world.set_object_pose(OBJECT, T_home)
                    world.set_object_pose("mug", mug_home)
                    place_occluder(world, T_home[:2, 3], motion)
                    world.wait_sim(0.2)
                    res = track(world, scene0, mask, motion, cams)
                    out["tracking"].append(res)
                    if motion == "easy" and cams == ("left",):
                        easy_state = res.pop("_scene")
                    res.pop("_scene", None)
            if args.refine and easy_state is not None:
                scene_tracked = easy_state
                # The tracked motion, recovered from what the tracker did to the Gaussians.
                world.set_object_pose("mug", mug_home)
                T_total = _applied_motion(scene0, scene_tracked, mask)
                # Put the block where the easy motion left it for the second scan.
                world.set_object_pose(OBJECT, _easy_end(T_home))
                world.wait_sim(0.2)
                out["refine"] = refine_comparison(
                    world, scene0, scene_tracked, mask, T_total, splat_config, track_config, scan
                )
                out["refine_load"] = _loadavg().split()[:3]
    if "drawer" in motions:
        with SimWorld(drawer_spec()) as world:
            scene0, mask, out["drawer_scene"] = scan_and_build(
                world, lambda means, frames: label_mask(means, frames, DRAWER_PARTS, parts=True)
            )
            for cams in camera_sets:
                world.set_drawer(CABINET, 0.0)
                world.wait_sim(0.2)
                res = track(world, scene0, mask, "drawer", cams)
                res.pop("_scene", None)
                out["tracking"].append(res)
    _print_tracking(out["tracking"], " ".join(_loadavg().split()[:3]))
    if "refine" in out:
        _print_refine(out["refine"], " ".join(out["refine_load"]))
    out["load_end"] = _loadavg().split()[:3]
    return out


def _loadavg() -> str:
    with open("/proc/loadavg") as f:
        return f.read()


def _easy_end(T_home: np.ndarray) -> np.ndarray:
    T = T_home.copy()
    T[1, 3] += 0.10
    return T


def _applied_motion(scene0, scene1, mask) -> np.ndarray:
    """The rigid motion [4,4] that took the selected Gaussians of ``scene0`` to ``scene1``."""
    from track.rigid import kabsch

    return kabsch(scene0.means[mask].numpy(), scene1.means[mask].numpy())
