"""``graspsplats track SCENE --seed N --target NAME --motion M``: live tracking in the sim."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from app.dataset_args import nonnegative_float, nonnegative_int, positive_float, positive_int


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "track",
        help="track an object of a built scene while the simulator moves it",
        description=(
            "Load a scene built from a simulated scan, start the same simulated world, select "
            "an object (by its ground-truth name, or by text through the scene's features), "
            "move it in the simulator (smoothly, one camera frame per step) and track it live "
            "with the fixed camera(s): each step prints the tracker's status, where the motion "
            "came from (2-D tracks, tracks refined by ICP on the live depth, ICP alone), "
            "inliers, its update time and the pose error against the simulator's truth; "
            "a search over turns about the vertical, when one ran, is printed as 'settle'. "
            "Ends with a JSON summary. The world must be the one the scene was scanned in "
            "(the same --seed or --spec as graspsplats capture)."
        ),
    )
    p.add_argument("scene", type=Path, help="scene folder written by graspsplats build")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--seed", type=nonnegative_int, help="the random arrangement the scan used")
    src.add_argument("--spec", type=Path, help="the scene spec JSON the scan used")
    sel = p.add_mutually_exclusive_group(required=True)
    sel.add_argument(
        "--target",
        nargs="+",
        help='ground-truth object or part names stored in the scene, e.g. "block" or '
        '"drawer/drawer drawer/front drawer/handle" (the drawer that slides)',
    )
    sel.add_argument("--object", help='object text, through the scene\'s features ("mug")')
    p.add_argument(
        "--motion",
        default="easy",
        choices=("easy", "medium", "hard", "drawer"),
        help="easy: 10 cm shift; medium: 180° turn; hard: 10 cm + 90°; drawer: open the "
        "drawer of --move by --drawer-cm (default easy)",
    )
    p.add_argument(
        "--move",
        default=None,
        help="simulated object to move (default: the target's object name)",
    )
    p.add_argument(
        "--drawer-cm", type=nonnegative_float, default=12.0, help="drawer opening [cm] (12)"
    )
    p.add_argument("--cameras", nargs="+", default=["left"], help="tracking cameras (left)")
    p.add_argument("--duration", type=positive_float, default=3.0, help="motion length [sim s] (3)")
    p.add_argument(
        "--rate", type=positive_float, default=15.0, help="camera frames per sim second (15)"
    )
    p.add_argument(
        "--rest",
        type=nonnegative_float,
        default=1.0,
        help="tracking with the object at rest after the motion [sim s] (1); then, as the "
        "engine does when tracking stops, one search for a turn the tracking missed",
    )
    p.add_argument(
        "--icp",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="refine each step against the live depth (default on)",
    )
    p.add_argument("--save", type=Path, default=None, help="write the tracked scene here")
    p.add_argument("--json", action="store_true", help="print only the JSON summary")
    p.add_argument("--threads", type=positive_int, default=2, help="torch CPU threads (2)")
    p.set_defaults(func=run)
    return p


def _select(scene: Any, args: argparse.Namespace) -> tuple[Any, str]:
    """The tracked Gaussians [N] bool and a description."""
    import torch

    if args.object is not None:
        from splat.query import SceneQuery

        sel = SceneQuery(scene).object(args.object)
        if not len(sel):
            raise ValueError(f"track: --object {args.object!r} selected nothing: {sel.reason}")
        return sel.mask(len(scene)), f"text {args.object!r}"
    from splat.ground_truth import scene_ground_truth

    gt = scene_ground_truth(scene)
    if gt is None:
        raise ValueError(
            f"track: {args.scene} stores no ground-truth labels (build it from a labelled "
            "simulated scan), so --target cannot be used; try --object TEXT"
        )
    mask = torch.zeros(len(scene), dtype=torch.bool)
    for name in args.target:
        m = gt.part_mask(name) if "/" in name else gt.object_mask(name)
        if m is None:
            known = gt.part_names if "/" in name else gt.object_names
            raise ValueError(f"track: --target {name!r} is not in the scene's labels {known}")
        mask |= torch.from_numpy(m)
    return mask, "ground truth " + "+".join(args.target)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from app.tracking import TrackingSession
    from robot_io.sim.motions import drawer_pose, motion_increments, smoothstep
    from robot_io.sim.spec import load_spec, random_spec
    from robot_io.sim.world import SimWorld
    from splat.ply import load_scene, save_scene
    from track.config import IcpConfig, TrackConfig
    from track.rigid import pose_error

    torch.set_num_threads(args.threads)
    os.environ.setdefault("MUJOCO_GL", "egl")
    scene = load_scene(args.scene)
    mask, how = _select(scene, args)
    if not bool(mask.any()):
        raise ValueError(f"track: the selection ({how}) holds no Gaussians")
    spec = random_spec(args.seed) if args.seed is not None else load_spec(args.spec)
    move = args.move or (args.target[0].split("/")[0] if args.target else None)
    if move is None:
        raise ValueError("track: with --object, say which simulated object moves (--move NAME)")
    steps = max(2, round(args.duration * args.rate))
    drawer = args.motion == "drawer"
    say = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    summary: dict[str, Any] = {
        "scene": str(args.scene),
        "selection": how,
        "selected": int(mask.sum()),
        "motion": args.motion,
        "moved": move,
        "cameras": list(args.cameras),
        "icp": bool(args.icp),
    }
    with SimWorld(spec) as world:
        if move not in world.object_names:
            raise ValueError(f"track: --move {move!r} is not in the world {world.object_names}")
        if drawer:
            truth = lambda: drawer_pose(world)  # noqa: E731 (only the "drawer" cabinet)
            if move != "drawer":
                raise ValueError("track: --motion drawer moves the cabinet named 'drawer'")
        else:
            truth = lambda: world.object_pose(move)  # noqa: E731
        T0 = truth()
        # --cameras names the cameras to track: all of them, not the best one.
        config = TrackConfig(max_cameras=0, icp=IcpConfig(every=1 if args.icp else 0))
        session = TrackingSession(scene, mask, config, name=how)
        sampled = session.start([world.render(c, labels=False) for c in args.cameras])
        summary["points_sampled"] = sampled
        moves = (
            smoothstep(steps) * args.drawer_cm / 100
            if drawer
            else motion_increments(args.motion, steps)
        )
        rows = []
        rest = [None] * max(0, round(args.rest * args.rate))
        for k, m in enumerate([*moves, *rest]):
            if m is None:
                pass  # at rest
            elif drawer:
                world.set_drawer(move, float(m))
            else:
                world.perturb(move, m)
            world.wait_sim(1.0 / args.rate)
            st = session.step([world.render(c, labels=False) for c in args.cameras])
            e_t, e_r = pose_error(st.T_total @ T0, truth())
            row = {
                "step": k + 1,
                "status": st.status,
                "source": st.source,
                "points": st.points,
                "inliers": st.inliers,
                "err_cm": round(e_t * 100, 3),
                "err_deg": round(e_r, 3),
                "ms": round(st.seconds * 1000, 2),
            }
            if st.reason:
                row["reason"] = st.reason
            rows.append(row)
            if st.settle is not None:
                row["settle"] = st.settle.summary()
            say(
                f"step {k + 1:>3} {st.status:<5} {st.source or '-':<10} "
                f"inliers {st.inliers:>3}/{st.points:<3} {st.seconds * 1000:6.1f} ms  "
                f"error {e_t * 100:5.2f} cm {e_r:5.2f}°"
                + (f"  ({st.reason})" if st.reason else "")
                + (f"  settle: {_settle_text(st.settle)}" if st.settle is not None else "")
            )
        # As the engine does when tracking stops: one last search for a missed turn.
        found = session.stop(lambda: [world.render(c, labels=False) for c in args.cameras])
        if found is not None:
            e_t, e_r = pose_error(session.tracker.T_total @ T0, truth())
            rows.append(
                {
                    **rows[-1],
                    "step": "stop",
                    "err_cm": round(e_t * 100, 3),
                    "err_deg": round(e_r, 3),
                    "ms": round(found.seconds * 1000, 2),
                    "settle": found.summary(),
                }
            )
            say(
                f"stop             settle {found.seconds * 1000:6.1f} ms  "
                f"error {e_t * 100:5.2f} cm {e_r:5.2f}°  settle: {_settle_text(found)}"
            )
    ms = sorted(r["ms"] for r in rows if r["step"] != "stop")
    summary.update(
        steps=sum(r["step"] != "stop" for r in rows),
        lost_steps=sum(r["status"] == "lost" for r in rows if r["step"] != "stop"),
        final_err_cm=rows[-1]["err_cm"],
        final_err_deg=rows[-1]["err_deg"],
        rate_hz_median=round(1000.0 / ms[len(ms) // 2], 1),
        final_motion=np.round(session.tracker.T_total, 5).tolist(),
    )
    if args.save is not None:
        summary["saved"] = str(save_scene(scene, args.save))
    print(json.dumps(summary))
    return 0


def _settle_text(found: Any) -> str:
    if found.accepted:
        return f"turned {found.yaw_deg:.0f}° (score {found.score_now:.2f} -> {found.score:.2f})"
    return f"kept ({found.reason})"
