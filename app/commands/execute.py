"""``graspsplats execute SCENE --object TEXT --part TEXT --robot sim``: propose, approve, grasp.

The text query (object/part on a Gaussian scene) is not wired in yet, so on a simulated
scene the part comes from ground-truth labels (``--gt-part mug/handle``): a short scan
through franky, its labelled frames back-projected into a point cloud, ``propose_grasps`` on
the labelled part. The top grasp becomes a plan, which is printed with an approval token;
nothing moves until the same command runs again with ``--approve TOKEN`` (or the operator
types the token at the prompt). A JSON result is printed at the end.

Two runs of a simulated scan can differ by a fraction of a millimetre, so the dry run saves
the exact plan it printed (``--plan-file``) and the approving run executes that file; the
token binds it to the plan's content hash and the scene's version (the hash of the spec).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

# Fixed so that a token printed by a dry run is recomputed by the approving run (another
# process); see robot_io.approval: the token proves the plan was seen, not who saw it.
CLI_SECRET = b"graspsplats-cli-approval"


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("execute", help="propose a grasp, show the plan, execute it when approved")
    p.add_argument(
        "scene", help="scene spec JSON, a simulated data set folder, or seed:N (random scene)"
    )
    p.add_argument("--object", required=True, help="object to grasp (e.g. mug)")
    p.add_argument("--part", required=True, help="part to grasp (e.g. handle)")
    p.add_argument("--robot", default="sim", help="'sim' (franky-sim) or the FR3's IP address")
    p.add_argument(
        "--gt-part",
        help="ground-truth part label OBJECT/PART to grasp (default OBJECT/PART from the query)",
    )
    p.add_argument("--approve", metavar="TOKEN", help="execute the plan this token approves")
    p.add_argument(
        "--plan-file",
        type=Path,
        default=Path("graspsplats-plan.json"),
        help="where the dry run saves the plan it shows (default %(default)s)",
    )
    p.add_argument("--frames", type=int, default=6, help="wrist frames of the scan (6)")
    p.add_argument("--rank", type=int, default=0, help="which proposal to plan (0 = top)")
    p.add_argument("--lift", type=float, default=0.10, help="lift height [m] (0.10)")
    p.add_argument("--hold", type=float, default=3.0, help="hold time [s] (3)")
    p.set_defaults(func=run)
    return p


# ---------------------------------------------------------------------------- helpers
def gt_part_cloud(frames, part: str, stride: int = 2):
    """Scene points [N, 3], part mask [N] and camera centres [C, 3] from labelled frames.

    Pixels of the robot are left out (the arm is not part of the scene to grasp in).
    """
    pts, masks, cams = [], [], []
    for f in frames:
        if f.labels is None:
            raise ValueError(f"frame of camera {f.camera!r} has no labels; --gt-part needs them")
        names = f.labels.part_names
        if part not in names:
            raise ValueError(f"no part labelled {part!r}; parts: {list(names[1:])}")
        from robot_io.geometry import backproject

        p, uv = backproject(f.depth, f.K, f.T_world_cam, stride=stride)
        pid = f.labels.part_ids[uv[:, 1], uv[:, 0]]
        keep = pid != names.index("robot/arm")
        pts.append(p[keep])
        masks.append(pid[keep] == names.index(part))
        cams.append(f.T_world_cam[:3, 3])
    points, mask = np.concatenate(pts), np.concatenate(masks)
    if not mask.any():
        raise ValueError(f"part {part!r} is not seen in any frame of the scan")
    return points, mask, np.stack(cams)


def propose_sim_grasps(world, robot, part: str, frames: int = 6):
    """Scan ``world`` through ``robot`` and propose grasps on the ground-truth ``part``."""
    from grasp import GraspConfig, propose_grasps
    from robot_io.scan import ScanConfig
    from robot_io.sim.capture import capture_scan

    scan = capture_scan(world, replace(ScanConfig(), frames=frames), robot=robot)
    points, mask, cams = gt_part_cloud(scan, part)
    z = world.spec.table.height_m
    return propose_grasps(
        points,
        mask,
        camera_positions=cams,
        table_plane=np.array([0.0, 0.0, 1.0, -z]),
        config=GraspConfig(),
    )


def scene_version(spec) -> str:
    """Version of a simulated scene: the hash of its spec (a fresh world is the same scene)."""
    text = json.dumps(spec.to_json(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_scene(text: str):
    from robot_io.sim.spec import load_spec, parse_spec, random_spec

    if text.startswith("seed:"):
        return random_spec(int(text[5:]))
    path = Path(text)
    if path.is_dir():
        from robot_io.dataset import load_dataset

        scene = load_dataset(path).meta.get("scene")
        if not isinstance(scene, dict):
            raise ValueError(f"{path}: data set has no simulated scene in its meta")
        scene = {k: v for k, v in scene.items() if k != "ground_truth"}
        return parse_spec(scene, source=str(path))
    return load_spec(path)


def _write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------- command
def run(args: argparse.Namespace) -> int:
    from robot_io.approval import ApprovalGate
    from robot_io.execute import Executor
    from robot_io.franky_robot import FrankyRobot, RobotConfig
    from robot_io.plans import PlanConfig, grasp_plan, plan_from_dict

    if args.robot != "sim":
        raise RuntimeError(
            f"--robot {args.robot}: executing on a real FR3 needs the text query on a Gaussian "
            "scene, which is not wired in yet; use --robot sim with --gt-part"
        )
    spec = load_scene(args.scene)
    part = args.gt_part or f"{args.object}/{args.part}"
    version = scene_version(spec)
    gate = ApprovalGate(version, secret=CLI_SECRET)

    from robot_io.sim.world import SimWorld

    with SimWorld(spec) as world:
        robot = FrankyRobot(RobotConfig(hostname=world.hostname))
        plan = None
        if args.approve and args.plan_file.is_file():
            saved = json.loads(args.plan_file.read_text())
            plan = plan_from_dict(saved["plan"])
            if saved.get("scene_version") != version:
                print(
                    f"graspsplats execute: the plan in {args.plan_file} was made for scene "
                    f"version {saved.get('scene_version')}, this scene is {version}: stale",
                    file=sys.stderr,
                )
                return 1
        if plan is None:
            result = propose_sim_grasps(world, robot, part, frames=args.frames)
            if not result.grasps:
                print(json.dumps({"ok": False, "reason": result.reason}))
                return 1
            if args.rank >= len(result.grasps):
                raise ValueError(f"--rank {args.rank}: only {len(result.grasps)} grasps")
            g = result.grasps[args.rank]
            plan = grasp_plan(
                g.T_world_grasp,
                g.width_m,
                world.T_world_base,
                replace(PlanConfig(), lift_m=args.lift, hold_s=args.hold),
                target=args.object,
                meta={"part": part, "score": round(float(g.score), 6)},
            )
        print(plan.describe())
        executor = Executor(
            robot, gate, object_pose=world.object_pose, sleep=lambda s: world.wait_sim(s)
        )
        token = gate.issue(plan).token
        executor.reach.check_plan(plan, robot.state().q, robot.state().T_base_ee)
        print(f"plan hash {plan.content_hash()[:16]}, scene version {version}")
        if not args.approve:
            _write_atomic(
                args.plan_file,
                json.dumps({"plan": plan.to_dict(), "scene_version": version}, indent=1),
            )
            if not sys.stdin.isatty():
                print(f"approval token: {token}")
                print(
                    f"dry run: nothing moved; saved the plan to {args.plan_file}; run again "
                    f"with --approve {token} to execute it"
                )
                return 0
            typed = input(f"type the token {token} to execute this plan (anything else aborts): ")
            if typed.strip() != token:
                print("not approved; nothing moved")
                return 1
            args.approve = typed.strip()
        from robot_io.approval import ApprovalError

        try:
            res = executor.execute(plan, args.approve)
        except ApprovalError as e:
            print(f"graspsplats execute: refused: {e}", file=sys.stderr)
            return 1
        print(json.dumps(res.to_dict(), indent=2))
        return 0 if res.ok else 1
