"""``graspsplats execute SCENE --object TEXT --part TEXT --robot sim|IP``: plan, approve, grasp.

SCENE is a built Gaussian scene (``graspsplats build``) or, on the simulator, ``seed:N`` /
a scene spec JSON / a simulated data set, which is scanned and built first. The engine
queries the text on the Gaussians, proposes grasps on the part, plans the chosen one
(reach-checked) and prints it with an approval token. Nothing moves until the operator
approves that exact plan: at the prompt (typing the token), or in a later run with
``--approve TOKEN``, which executes the plan the dry run saved (``--plan-file``) when the
token is that plan's and the scene is unchanged (re-planning could differ by float noise in
the renders, which would need a new approval). A JSON result is printed at the end.

``--robot sim`` runs franky-sim's FR3 on the scene's tabletop (the spec stored with the
scene, or ``--seed``/``--spec``); ``--robot IP`` drives a real FR3, with the world→base
transform from ``--calibration``.

Tasks: after the grasp, ``--place-at X,Y[,YAW]`` puts the object down with its centre at
table point (X, Y) [m, world] turned YAW [deg], ``--place-on TEXT`` on a free, flat spot of
what TEXT selects (``Engine.plan_place_on``), ``--put-back`` puts it back where it was,
``--release`` opens the hand where it is; ``--home`` ends with a joint-space move home.
``--open-m D`` (with ``--object drawer --part handle``) pulls the drawer's handle D m, and
``--close`` pushes it back. The dry run plans the whole chain, each plan from where the one
before ends, and shows every plan; one token approves them all, and ``--approve`` runs them
in order, each through the engine's gate, stopping at the first that fails. With
``--robot sim`` the result carries the simulator's ground truth under ``truth``.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import hmac
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from app.dataset_args import nonnegative_float, nonnegative_int, positive_int
from robot_io.files import write_file_atomic

# Fixed so that a token printed by a dry run is recomputed by the approving run (another
# process): the token proves the plan was seen, not who saw it (see robot_io.approval).
CLI_SECRET = b"graspsplats-cli-approval"
TOKEN_CHARS = 12


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "execute", help="query a part, show the grasp plan, execute it when approved"
    )
    p.add_argument(
        "scene",
        help="built scene folder, or (simulator) seed:N, a scene spec JSON or a simulated data set",
    )
    p.add_argument("--object", required=True, help="object to grasp (e.g. mug)")
    p.add_argument("--part", default="", help="part to grasp (e.g. handle; default: anywhere)")
    p.add_argument("--negatives", nargs="*", default=[], help="extra negative texts")
    p.add_argument("--robot", default="sim", help="'sim' (franky-sim) or the FR3's IP address")
    p.add_argument(
        "--seed", type=nonnegative_int, default=None, help="simulated tabletop of this seed"
    )
    p.add_argument("--spec", default=None, help="simulated tabletop from this spec JSON")
    p.add_argument("--calibration", default=None, help="calibration file (--robot IP)")
    p.add_argument("--approve", metavar="TOKEN", help="execute the plan this token approves")
    p.add_argument(
        "--plan-file",
        type=Path,
        default=Path("graspsplats-plan.json"),
        help="where the dry run saves the plan it shows (default %(default)s)",
    )
    p.add_argument(
        "--frames", type=positive_int, default=30, help="wrist frames when scanning (30)"
    )
    p.add_argument("--iterations", type=positive_int, default=None, help="optimisation iterations")
    p.add_argument(
        "--rank", type=nonnegative_int, default=0, help="which proposal to plan (0 = top)"
    )
    p.add_argument("--lift", type=nonnegative_float, default=0.10, help="lift height [m] (0.10)")
    p.add_argument("--hold", type=nonnegative_float, default=3.0, help="hold time [s] (3)")
    after = p.add_mutually_exclusive_group()
    after.add_argument(
        "--place-at",
        type=place_at,
        metavar="X,Y[,YAW]",
        help="after the grasp, put the object down with its centre at table point X,Y [m, "
        "world], turned YAW [deg] (default 0)",
    )
    after.add_argument(
        "--place-on",
        metavar="TEXT",
        help="after the grasp, put the object on (or in) what TEXT selects (pan, block): a "
        "free, flat spot on it, at the height of its top",
    )
    after.add_argument(
        "--put-back", action="store_true", help="after the grasp, put it back where it was"
    )
    after.add_argument(
        "--release", action="store_true", help="after the grasp, open the hand where it is"
    )
    p.add_argument("--home", action="store_true", help="end with a joint-space move home")
    p.add_argument(
        "--open-m",
        type=positive_float,
        default=None,
        metavar="D",
        help="open the drawer: grasp --object's --part (drawer, handle) and pull D m",
    )
    p.add_argument("--close", action="store_true", help="then push the drawer shut again")
    p.set_defaults(func=run)
    return p


def place_at(text: str) -> tuple[float, float, float | None]:
    """``X,Y`` or ``X,Y,YAW`` [m, m, deg] -> (x_m, y_m, yaw_deg or None)."""
    parts = [t.strip() for t in text.split(",")]
    try:
        values = [float(t) for t in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(
            f"--place-at {text!r}: expected X,Y or X,Y,YAW (numbers, metres and degrees)"
        )
    return values[0], values[1], values[2] if len(values) == 3 else None


def positive_float(text: str) -> float:
    v = nonnegative_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return v


def task_steps(args: argparse.Namespace) -> list[tuple[str, dict]]:
    """The engine's plan_* verbs the options ask for, in order."""
    if args.close and args.open_m is None:
        raise ValueError("--close pushes back the drawer this run opens: pass --open-m D too")
    if args.open_m is not None:
        if args.place_at or args.place_on or args.put_back or args.release:
            raise ValueError(
                "--open-m opens a drawer: it takes no --place-at/--place-on/--put-back/--release"
            )
        texts = {"object": args.object, "part": args.part or "handle"}
        steps = [("plan_open_drawer", {"distance_m": args.open_m, **texts})]
        steps += [("plan_close_drawer", {})] if args.close else []
    else:
        steps = [("plan_grasp", {"index": args.rank})]
        if args.place_at:
            x, y, yaw = args.place_at
            steps.append(("plan_place", {"x_m": x, "y_m": y, "yaw_deg": yaw}))
        elif args.place_on is not None:
            if not args.place_on.strip():
                raise ValueError("--place-on: the text is empty; name what to put it on (pan)")
            steps.append(("plan_place_on", {"text": args.place_on}))
        elif args.put_back:
            steps.append(("plan_put_back", {}))
        elif args.release:
            steps.append(("plan_release", {}))
    if args.home:
        steps.append(("plan_home", {}))
    return steps


# ---------------------------------------------------------------------------- helpers
def gt_part_cloud(frames, part: str, stride: int = 2):
    """Scene points [N, 3], part mask [N] and camera centres [C, 3] from labelled frames
    (the ground-truth comparison of the benchmarks; the command uses the text query).

    Pixels of the robot are left out (the arm is not part of the scene to grasp in).
    """
    from robot_io.geometry import backproject

    pts, masks, cams = [], [], []
    for f in frames:
        if f.labels is None:
            raise ValueError(f"frame of camera {f.camera!r} has no labels")
        names = f.labels.part_names
        if part not in names:
            raise ValueError(f"no part labelled {part!r}; parts: {list(names[1:])}")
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


def propose_sim_grasps(
    world, robot, part: str, frames: int = 6, front_views: int = 0, config=None, scan=None
):
    """Scan ``world`` through ``robot`` and propose grasps on the ground-truth ``part``
    (``front_views``: extra views of cabinet fronts, which the scan arc does not see;
    ``config``: a ``GraspConfig``, default ``GraspConfig()``; ``scan``: the labelled frames
    of an earlier scan of ``world`` to propose on instead, taken with the objects where they
    are now)."""
    from grasp import GraspConfig, propose_grasps
    from robot_io.scan import ScanConfig
    from robot_io.sim.capture import capture_scan

    if scan is None:
        scan_config = replace(ScanConfig(), frames=frames, front_views=front_views)
        scan = capture_scan(world, scan_config, robot=robot)
    points, mask, cams = gt_part_cloud(scan, part)
    z = world.spec.table.height_m
    return propose_grasps(
        points,
        mask,
        camera_positions=cams,
        table_plane=np.array([0.0, 0.0, 1.0, -z]),
        config=GraspConfig() if config is None else config,
    )


def cli_token(plan_hash: str, scene_id: str) -> str:
    msg = f"{plan_hash}|{scene_id}".encode()
    return hmac.new(CLI_SECRET, msg, hashlib.sha256).hexdigest()[:TOKEN_CHARS]


def _scene_id(path: Path) -> str:
    """Content hash of a saved scene: same files, same plan, same token."""
    h = hashlib.sha256()
    for f in sorted(path.iterdir()):
        if f.is_file() and f.name != "report.json":
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _sim_spec(args: argparse.Namespace, scene_meta: dict | None):
    from robot_io.sim.spec import load_spec, parse_spec, random_spec

    if args.spec:
        return load_spec(args.spec)
    if args.seed is not None:
        return random_spec(args.seed)
    text = args.scene
    if text.startswith("seed:"):
        return random_spec(int(text[5:]))
    path = Path(text)
    if scene_meta and isinstance(scene_meta.get("sim_spec"), dict):
        return parse_spec(scene_meta["sim_spec"], source=f"{path} (scene metadata)")
    if path.is_dir() and (path / "dataset.json").is_file():
        from robot_io.dataset import load_dataset

        spec = load_dataset(path).meta.get("scene")
        if not isinstance(spec, dict):
            raise ValueError(f"{path}: data set has no simulated scene in its meta")
        return parse_spec({k: v for k, v in spec.items() if k != "ground_truth"}, source=str(path))
    if path.suffix == ".json" and path.is_file():
        return load_spec(path)
    raise ValueError(
        f"{text}: no simulated tabletop known for this scene; pass --seed N or --spec FILE"
    )


# ---------------------------------------------------------------------------- command
def run(args: argparse.Namespace) -> int:
    # The simulated world's spec lives in a folder of its own for the run, removed after it.
    with contextlib.ExitStack() as stack:
        return _run(args, stack)


def _run(args: argparse.Namespace, stack: contextlib.ExitStack) -> int:
    from app.engine import AppConfig, Engine, VerbRefusedError
    from app.sources import RobotOnlySource, SimSource, SimSourceConfig
    from robot_io.plans import PlanConfig

    scene_path = Path(args.scene)
    from splat.ply import JSON_NAME, is_saved_scene, read_scene_json

    built = is_saved_scene(scene_path)
    meta = None
    if built:
        meta = read_scene_json(scene_path / JSON_NAME).get("metadata")
    if args.robot == "sim":
        spec = _sim_spec(args, meta)
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="graspsplats-spec-")))
        (tmp / "spec.json").write_text(json.dumps(spec.to_json()))
        source = SimSource(SimSourceConfig(spec=str(tmp / "spec.json"), scan_frames=args.frames))
    else:
        if not built:
            raise ValueError(f"--robot {args.robot}: pass a built scene of the real workspace")
        source = RobotOnlySource(args.robot, args.calibration)
    config = AppConfig(plan=replace(PlanConfig(), lift_m=args.lift, hold_s=args.hold))
    if args.iterations is not None:
        config = replace(config, splat=replace(config.splat, iterations=args.iterations))
    with Engine(source, config) as engine:
        kept = _kept_scene(args.plan_file, spec) if not built and args.approve else None
        if built:
            engine.load(scene_path)
            scene_id = _scene_id(scene_path)
        elif kept is not None:  # the scene the dry run scanned, built and planned on
            engine.load(kept)
            scene_id = _scene_id(kept)
        else:
            from app.terminal import terminal_progress

            bar = terminal_progress()
            engine.add_listener(
                lambda ev: (
                    bar(ev.data["stage"], ev.data["done"], ev.data["total"])
                    if ev.kind == "progress"
                    else None
                )
            )
            engine.scan()
            engine.build()
            if args.approve:  # nothing kept to approve on: the token is refused as stale
                scene_id = f"scan-{os.getpid()}-{id(engine):x}"
            else:  # kept beside the plan file, so that --approve runs on the same scene
                kept = kept_scene_dir(args.plan_file)
                engine.save(kept)
                scene_id = _scene_id(kept)
                print(f"kept the scene the plan is made on in {kept} (--approve reuses it)")
        if args.approve:
            # Execute exactly the plans the token approved (saved by the dry run); re-planning
            # could differ by float noise in the renders and would need a new approval.
            refusal, plans = _approved_plans(args.plan_file, args.approve, scene_id)
            if refusal:
                print(f"graspsplats execute: refused: {refusal}", file=sys.stderr)
                return 1
            q = None
        else:
            steps = task_steps(args)
            q = None
            if steps[0][0] == "plan_grasp":
                q = engine.query(args.object, args.part, args.negatives)
                if q.reason:
                    reason = f"query: {q.reason}"
                    print(json.dumps({"ok": False, "reason": reason, "query": q.summary()}))
                    return 1
                grasps = engine.propose_grasps()
                if not grasps.grasps:
                    print(json.dumps({"ok": False, "reason": grasps.reason, "query": q.summary()}))
                    return 1
                if not 0 <= args.rank < len(grasps.grasps):
                    raise ValueError(f"--rank {args.rank}: only {len(grasps.grasps)} grasps")
            chain, refusals = None, []
            ranks = [args.rank]
            if steps[0][0] == "plan_grasp" and len(steps) > 1:
                # A grasp whose later steps (the place, the way home) the arm cannot follow
                # gives way to the next ones, as plan_grasp passes over unreachable grasps.
                ranks += list(range(args.rank + 1, min(len(grasps.grasps), args.rank + 5)))
            for r in ranks:
                tried = steps
                if steps[0][0] == "plan_grasp":
                    tried = [("plan_grasp", {**steps[0][1], "index": r}), *steps[1:]]
                try:
                    chain = engine.plan_chain(tried)
                    break
                except VerbRefusedError as e:
                    refusals.append(f"grasp {r}: {e}" if len(ranks) > 1 else str(e))
            if chain is None:
                print(json.dumps({"ok": False, "reason": "; ".join(refusals[:2])}))
                return 1
            plans = [p.plan for p in chain]
            joined = "+".join(p.plan_hash for p in chain)
            token = cli_token(joined, scene_id)
            for p in chain:
                print(p.description)
            print(f"plan hash {joined[:16]}, scene {scene_id}")
            args.plan_file.parent.mkdir(parents=True, exist_ok=True)
            write_file_atomic(
                args.plan_file,
                json.dumps(
                    {
                        "plans": [p.to_dict() for p in plans],
                        "plan_hash": joined,  # the plans' hashes, joined by "+"
                        "scene_id": scene_id,
                    },
                    indent=1,
                ).encode(),
            )
            what = "plan" if len(plans) == 1 else f"{len(plans)} plans"
            if not sys.stdin.isatty():
                print(f"approval token: {token}")
                print(
                    f"dry run: nothing moved; saved the {what} to {args.plan_file}; run again "
                    f"with --approve {token} to execute"
                )
                return 0
            typed = input(f"type the token {token} to execute the {what} (anything else aborts): ")
            if typed.strip() != token:
                print("not approved; nothing moved")
                return 1
        truth = _Truth(source) if args.robot == "sim" else None
        results = []
        for i, plan in enumerate(plans):
            try:
                # The hash names what was shown; executing needs it, through the same gate.
                prepared = engine.submit("adopt_plan", plan=plan).result()
                if args.approve:
                    print(prepared.description)
                result = engine.execute(prepared.plan_hash)
            except VerbRefusedError as e:
                print(f"graspsplats execute: refused at plan {i + 1}: {e}", file=sys.stderr)
                return 1
            results.append(result)
            if not result.ok:
                break
        ok = len(results) == len(plans) and all(r.ok for r in results)
        out = {
            "ok": ok,
            "query": None if q is None else q.summary(),
            "execution": results[-1].to_dict() if len(plans) == 1 else None,
            "hand": engine.state().hand,
        }
        if len(plans) > 1:
            out["executions"] = [r.to_dict() for r in results]
            if not ok:
                failed = len(results) - 1
                out["failed_plan"] = failed + 1
                out["reason"] = f"plan {failed + 1} ({plans[failed].kind}): {results[-1].reason}"
        if truth is not None:
            out["truth"] = truth.report(plans, engine.config.execute)
        print(json.dumps(out, indent=2))
        return 0 if ok else 1


class _Truth:
    """The simulator's ground truth about a task: where the object ended, the hand, the arm,
    the drawers (judges only; the engine never reads it)."""

    def __init__(self, source):
        self.source = source
        self.start = {n: source.object_pose(n) for n in source.object_names}
        self.start_ee = source.world.ee_pose()  # the hand, as the physics has it

    def report(self, plans, execute_config, carried_from: _Truth | None = None) -> dict:
        """``carried_from``: the truth taken when a carry (place, put-back) began with the
        object already in the hand; its landing is then also judged against where the hand's
        plan carries the object as it sat in the hand (``carry_error_m``)."""
        from robot_io.franky_robot import RobotConfig

        world, robot = self.source.world, self.source.robot
        st = robot.state()
        home = np.asarray(getattr(robot, "config", RobotConfig()).home_q_rad)
        out: dict = {
            "gripper_empty": not world.finger_contacts(),
            "gripper_width_m": round(float(st.gripper_width_m), 4),
            "arm_home": bool(np.max(np.abs(st.q - home)) < 0.02),
        }
        name = next((p.target for p in plans if p.target in self.start), "")
        if name:
            T = world.object_pose(name)
            out["object"] = name
            out["pose"] = np.round(T, 4).tolist()
            out["tilt_deg"] = round(float(np.degrees(np.arccos(np.clip(T[2, 2], -1, 1)))), 2)
            motion = next(
                (
                    p.meta["T_world_object_motion"]
                    for p in plans
                    if "T_world_object_motion" in p.meta
                ),
                None,
            )
            if motion is not None:
                target = (np.asarray(motion) @ self.start[name])[:2, 3]
                out["target_xy_m"] = np.round(target, 4).tolist()
                out["xy_error_m"] = round(float(np.linalg.norm(T[:2, 3] - target)), 4)
            carry = next((p for p in reversed(plans) if p.kind in ("place", "reset")), None)
            if carried_from is not None and carry is not None:
                # The plan puts the object, as it was seen in the hand, where it was asked:
                # an object pushed in the hand by the close lands off its pre-grasp target
                # by that push (``xy_error_m``), not off this one.
                put = next(s for s in carry.steps if getattr(s, "label", "") == "place")
                T_release = carry.T_world_base @ put.T_base_ee
                in_hand = np.linalg.inv(carried_from.start_ee) @ carried_from.start[name]
                aim = (T_release @ in_hand)[:2, 3]
                out["carry_target_xy_m"] = np.round(aim, 4).tolist()
                out["carry_error_m"] = round(float(np.linalg.norm(T[:2, 3] - aim)), 4)
                shift = carried_from.start[name][:2, 3] - self.start[name][:2, 3]
                out["moved_before_carry_m"] = round(float(np.linalg.norm(shift)), 4)
            on = next((p.meta["receptacle"] for p in plans if "receptacle" in p.meta), None)
            if on in self.start:  # a place on another object: does it rest on it?
                rest = world.rests_on(name, on)
                out["receptacle"] = on
                out["on"] = rest.pop("on")
                out["xy_to_receptacle_m"] = rest.pop("xy_to_receptacle_m")
                out["resting"] = rest  # what is under it, the gap, its bottom
        drawers = [o.name for o in self.source.spec.objects if o.type == "cabinet"]
        if drawers:
            out["drawer_opening_m"] = {n: round(world.drawer_opening(n), 4) for n in drawers}
        return out


def kept_scene_dir(plan_file: Path) -> Path:
    """Where a dry run on a scan made in that run (``seed:N``, a spec, a simulated data set)
    keeps the scene it planned on, for ``--approve`` to execute on the same scene."""
    return plan_file.with_name(plan_file.stem + "-scene")


def _kept_scene(plan_file: Path, spec) -> Path | None:
    """The kept scene of ``plan_file``'s dry run, if it was built on ``spec``'s tabletop."""
    from splat.ply import JSON_NAME, is_saved_scene, read_scene_json

    folder = kept_scene_dir(plan_file)
    if not is_saved_scene(folder):
        return None
    meta = read_scene_json(folder / JSON_NAME).get("metadata") or {}
    same = json.loads(json.dumps(spec.to_json()))
    return folder if meta.get("sim_spec") == same else None


def _approved_plans(plan_file: Path, token: str, scene_id: str):
    """``(None, plans)`` when ``token`` approves the plans saved in ``plan_file`` for this
    scene, else ``(reason, None)``."""
    from robot_io.files import read_json_file
    from robot_io.plans import plan_from_dict

    if not plan_file.is_file():
        return f"no saved plan at {plan_file}: run without --approve first", None
    saved = read_json_file(plan_file)
    if not isinstance(saved.get("plans"), list) or not saved["plans"]:
        return f"{plan_file} holds no plans (written by another version?): plan again", None
    plans = [plan_from_dict(d) for d in saved["plans"]]
    token = token.strip().lower()
    if "+".join(p.content_hash() for p in plans) != saved.get("plan_hash"):
        return f"{plan_file} was edited after the dry run (its plans no longer match)", None
    if not hmac.compare_digest(token, cli_token(saved["plan_hash"], saved.get("scene_id", ""))):
        return f"token {token} does not approve the plan in {plan_file} (mistyped?)", None
    if saved.get("scene_id") != scene_id:
        return (
            f"token {token} approved the plan for scene {saved.get('scene_id')}; the scene is "
            f"now {scene_id} (stale): run without --approve and approve again"
        ), None
    return None, plans
