"""Task success in franky-sim (issue 22): pick-and-place, place on another object, drawers.

Protocol. Per seed, a random tabletop arrangement (``robot_io.sim.spec.random_spec``:
cabinet, mug, screwdriver, pan, toy block) is scanned with the wrist camera (plus
``--front-views`` views of the cabinet's front, which the scan arc barely sees) and built
through the engine with the sim-labels features (simulator ground truth embedded by a real
text model: every figure here depends on it). Each row then runs on the same simulated world,
reset between rows (objects back where they stood, drawer shut, arm home: the harness, not the
operator), in a fresh engine that loads the built scene, through the operator's verbs (query,
propose_grasps, plan_*, execute with the plan's hash), as ``graspsplats execute`` runs them:

- ``place_at``: the mug, grasped whole (query "mug", no part: the issue's row asks for the
  object at the point, not for a part), to a clicked table point, then home. Held by its
  handle (``--place-part handle``) the pinch is a pivot that the mug's weight turns: of 4
  handle carries in an earlier run on seeds 10-15, 3 landed 3.2-12 cm off (one turned 90°
  in the pinch). The point is drawn
  at random (seeded) in the workspace until the engine plans grasp -> place -> home without
  refusing (a refused spot is refused before anything moves, as for an operator). Success:
  the mug within 2 cm of the point in x/y (its centre as the scan saw it, moved as the
  simulator moved the mug), tilted <= 10°, the gripper empty, the arm home.
- ``place_on``: the block on the pan (``plan_place_on("pan")``), then home. Success: the
  block rests on the pan (``SimWorld.rests_on``: a ray down from its centre meets the pan
  within 1.5 cm of its bottom), tilted <= 10°, the gripper empty, the arm home.
- ``drawer``: open the drawer by ``--open-m`` (query "drawer"/"handle", pull), then close it
  (push). Success: it opened >= 80 % of the asked distance and is then shut (<= 1 cm).
- ``chain``: as the operator runs it: query the mug's handle, propose, and plan the chain
  open the drawer by ``--chain-open-m`` -> home -> grasp -> place it in the drawer
  (``plan_place_on("drawer")``) -> home -> close in one ``plan_chain`` (each step planned from where
  the one before leaves the arm, the drawer and the hand), approved once
  (``execute_chain``). Success: every step ran, the drawer opened >= 80 % of the pull, the
  mug rests in the drawer (on its part ``drawer/drawer``), the drawer is shut again. The
  scan sees the drawer shut; the place into it is computed from the front's Gaussians as
  the pull moves them and assumptions on the unseen inside (``app.drawer_spot``).

After each place, with no new scan: the distance of the held object's Gaussian centroid to
where the truth put it (its centroid before the grasp moved by the object's true motion), and
the IoU of its object query against the per-Gaussian ground truth. The planning time of a
place (the plan_place / plan_place_on verb: receptacle query, spot check, reach, plan) is the
verb's wall time. For every place, the landing error vector and where it arose: the object's
pose in the hand at the start of the carry vs just before the hand opens (a slip in the hand),
and its motion from the opening to the end (after letting go).

Rates come with Wilson 95 % intervals and their n. Report seeds the settings were not tuned
on: the place-on settings (``PlaceConfig``'s height map) were tried on seed 0; the default
first seed is 10.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from app import bench_report as rep

ROWS = ("place_at", "place_on", "drawer", "chain")
QUICK_ROWS = ("place_at", "drawer")
TARGETS = {"place_at": 0.90, "place_on": 0.85, "drawer": 0.90, "chain": 0.80}
FOLLOW_TARGET_M = 0.01  # Gaussian centroid to truth after a place [m]
IOU_TARGET = 0.85
PLAN_TARGET_S = 0.3
XY_TOLERANCE_M = 0.02
TILT_TOLERANCE_DEG = 10.0
SHUT_M = 0.01  # a drawer this little open counts as shut [m]
CHAIN_TIMEOUT_S = 600.0  # the chain's execution is stopped after this (wall clock) [s]
FEATURES = "sim-labels (simulator ground truth embedded by a real text model)"
TUNED_ON = (0,)  # the seeds the spot-on settings were tried on (with 12 frames, 400 iterations)
SCENES = Path("bench-results/task-scenes")  # where each seed's scan and scene are kept
_WORKSPACE = ((0.38, 0.62), (-0.25, 0.25))  # where clicked points are drawn [m]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true", help="2 seeds, the place_at and drawer rows")
    p.add_argument("--seeds", type=int, default=None, help="arrangements (default 5; quick 2)")
    p.add_argument("--first-seed", type=int, default=10, help="first seed (tuned on 0)")
    p.add_argument("--rows", nargs="+", choices=ROWS, default=None, help="rows to run")
    p.add_argument("--scenes", type=Path, default=SCENES, help=f"kept scans, scenes ({SCENES})")
    # 8 frames and 200 iterations: what a 2-core CPU under load builds in ~10 min per seed
    p.add_argument("--scan-frames", type=int, default=8, help="wrist frames (8)")
    p.add_argument("--front-views", type=int, default=2, help="views of the cabinet front (2)")
    p.add_argument("--iterations", type=int, default=200, help="optimisation iterations (200)")
    p.add_argument("--open-m", type=float, default=0.12, help="drawer pull [m] (0.12)")
    # A mug held by its handle, with the hand's housing beside it, spanned 15.9 cm along the
    # pull on seed 0: the chain opens the drawer its whole travel (app.drawer_spot).
    p.add_argument(
        "--chain-open-m", type=float, default=0.18, help="the chain's drawer pull [m] (0.18)"
    )
    p.add_argument("--targets", type=int, default=8, help="clicked points tried per trial (8)")
    p.add_argument(
        "--place-part", default="", help="the mug's part place_at grasps ('' = whole; handle)"
    )
    p.add_argument("--report", type=Path, default=Path("bench-results"), help="report folder")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--jobs", type=int, default=1, help="arrangements run at once (1)")


@dataclass
class Trial:
    """One row on one seed: what happened and the measurements."""

    seed: int
    row: str
    success: bool = False
    stage: str = "setup"
    reason: str | None = None
    truth: dict = field(default_factory=dict)
    follow: list[dict] = field(default_factory=list)  # per place: centroid error, IoU
    landing: list[dict] = field(default_factory=list)  # per place: error vector, slip
    plan_place_s: list[float] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


class _KeptSource:
    """The seed's simulated source, shared by the rows' engines: ``scan`` replays the
    seed's scan (``frames``; None: scans), ``close`` leaves the world running (the run
    closes it)."""

    def __init__(self, inner: Any, frames: list | None):
        self._inner, self._frames = inner, frames

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def scan(self, progress: Callable = lambda *a: None) -> list:
        if self._frames is None:
            return self._inner.scan(progress)
        progress("scan", len(self._frames), len(self._frames))
        return list(self._frames)

    def close(self) -> None:
        return None


def _config(args):
    from app.engine import AppConfig
    from splat.config import SplatConfig

    splat = replace(SplatConfig(), iterations=args.iterations)
    return AppConfig(splat=splat, features="sim", preview_every=0)


def _prepare(seed: int, args, config, src) -> tuple[Path, list, dict]:
    """The seed's scene folder and scan (kept ones reused), and the build's figures."""
    from app.engine import Engine
    from robot_io.dataset import load_dataset, save_dataset

    out = args.scenes / f"seed{seed}-f{args.scan_frames}-v{args.front_views}-i{args.iterations}"
    if (out / "bench.json").exists():
        return (
            out / "scene",
            list(load_dataset(out / "scan").frames),
            json.loads((out / "bench.json").read_text()),
        )
    t0 = time.perf_counter()
    with Engine(_KeptSource(src, None), config) as eng:
        frames = eng.scan()
        eng.build()
        info = {"gaussians": len(eng.scene), "seconds": (eng.build_report or {}).get("seconds")}
        eng.save(out / "scene")
    save_dataset(frames, out / "scan", overwrite=True)
    info["scan_build_s"] = round(time.perf_counter() - t0, 2)
    tmp = out / "bench.json.tmp"  # written last, under a temp name: a kept seed is whole
    tmp.write_text(json.dumps(info, indent=2))
    tmp.replace(out / "bench.json")
    return out / "scene", list(frames), info


def _reset(src) -> None:
    """The harness puts the world back: objects where they stood, drawer shut, arm home."""
    from robot_io.franky_robot import MotionError, RobotConfig

    world, robot = src.world, src.robot
    for attempt in range(3):  # a busy CPU can time out franky-sim's UDP link; it reconnects
        try:
            robot.open(0.08)
            st = robot.state()
            if st.T_base_ee[2, 3] < 0.25:  # rise clear before the joint move
                up = st.T_base_ee.copy()
                up[2, 3] = 0.3
                robot.move(up)
            robot.move_joints(np.asarray(getattr(robot, "config", RobotConfig()).home_q_rad))
            break
        except MotionError:
            if attempt == 2:
                raise
    for name, T in src.home_poses.items():
        if name != "drawer":
            world.set_object_pose(name, T)
    for o in src.spec.objects:
        if o.type == "cabinet":
            world.set_drawer(o.name, 0.0)
    world.wait_sim(0.5)


class _Watch:
    """Listens to an execution's step events: the object's pose in the hand before each
    step and its world pose (ground truth, judges only)."""

    def __init__(self, src, name: str):
        self.src, self.name, self.poses = src, name, []

    def __call__(self, ev) -> None:
        if ev.kind == "progress" and ev.verb == "execute":
            w = self.src.world
            self.poses.append((ev.data["done"], w.ee_pose(), w.object_pose(self.name)))


def _landing(plan, watch: _Watch, T_end: np.ndarray, target_xy: np.ndarray) -> dict:
    """Where a place's landing error arose: in the hand during the carry, or after opening."""
    from robot_io.plans import Open

    k = next(i for i, s in enumerate(plan.steps) if isinstance(s, Open))
    first = next(((e, o) for d, e, o in watch.poses if d == 0), None)
    before = next(((e, o) for d, e, o in watch.poses if d == k), None)
    out = {"error_xy_m": np.round(T_end[:2, 3] - target_xy, 4).tolist()}
    if first is not None and before is not None:
        # The object's offset from the hand, in world axes, at the carry's start and at the
        # opening: a change is a slip in the hand.
        off0 = first[1][:3, 3] - first[0][:3, 3]
        off1 = before[1][:3, 3] - before[0][:3, 3]
        out["slip_in_hand_m"] = np.round(off1 - off0, 4).tolist()
        out["at_opening_error_xy_m"] = np.round(before[1][:2, 3] - target_xy, 4).tolist()
        out["after_opening_m"] = np.round(T_end[:3, 3] - before[1][:3, 3], 4).tolist()
    return out


def _follow(eng, name: str, c0: np.ndarray, T0: np.ndarray, T1: np.ndarray, mask) -> dict:
    """After a place: the Gaussian centroid of what was held vs the truth, and its query."""
    from splat.ground_truth import scene_ground_truth, selection_iou

    truth = _truly_moved(c0, T0, T1)
    err = float(np.linalg.norm(_centroid(eng, mask) - truth))
    out = {"object": name, "centroid_error_m": round(err, 4)}
    gt = scene_ground_truth(eng.scene)
    qr = eng.query(name)
    om = None if gt is None else gt.object_mask(name)
    out["iou"] = None if om is None else selection_iou(qr.object, om, gt.known)
    return out


def _truly_moved(
    c0: np.ndarray,  # [3] a point on the object (world) when it stood at T0
    T0: np.ndarray,  # [4, 4] the object's true pose then
    T1: np.ndarray,  # [4, 4] ... and now
) -> np.ndarray:  # [3] where the object's true motion took that point
    M = T1 @ np.linalg.inv(T0)
    return M[:3, :3] @ c0 + M[:3, 3]


def _centroid(eng, mask) -> np.ndarray:
    with eng.scene_lock:
        return eng.scene.means[mask.to(eng.scene.device)].detach().cpu().numpy().mean(axis=0)


def _pick(eng, t: Trial, obj: str, part: str, then: list, ranks: int = 5, before: list = ()):
    """Query, propose, and plan the chain ``before`` -> grasp -> ``then`` with the first of
    the top ``ranks`` grasps whose later steps the arm can follow (as ``graspsplats
    execute``)."""
    from app.engine import VerbRefusedError

    t.stage = "query"
    qr = eng.query(obj, part)
    if qr.reason:
        raise _TrialFailedError(f"query: {qr.reason}")
    t.stage = "grasp"
    g = eng.propose_grasps()
    if not g.grasps:
        raise _TrialFailedError(f"no grasp: {g.reason}")
    t.stage = "plan"
    refusals = []
    for r in range(min(ranks, len(g.grasps))):
        try:
            chain = eng.plan_chain([*before, ("plan_grasp", {"index": r}), *then])
        except VerbRefusedError as e:
            refusals.append(f"grasp {r}: {e}")
            continue
        gr = g.grasps[r]  # which grasp ran, for the reader of a failure
        t.truth.setdefault("grasps", []).append({
            "rank": r, "antipodal": gr.antipodal, "width_m": round(gr.width_m, 4),
            "score": round(gr.score, 4), "n_part_points": gr.n_part_points,
            "contacts_m": np.round(gr.contacts, 4).tolist(),
        })  # fmt: skip
        return qr, chain
    raise _TrialFailedError("; ".join(refusals[:2]))


class _TrialFailedError(Exception):
    """A trial's failure with its reason (not the run's)."""


def _execute(eng, t: Trial, prepared, stage: str, src=None):
    """Execute ``prepared``; a failure keeps its plan and log and, with the simulated
    ``src``, what touched the arm as each step began (where a blocked hand met what)."""
    t.stage = stage
    touched = _Touched(src)
    if src is not None:
        eng.add_listener(touched)
    try:
        res = eng.execute(prepared.plan_hash)
    finally:
        if src is not None:
            eng._listeners.remove(touched)
    if not res.ok:
        t.truth["failed_plan"] = prepared.description  # what ran, for the reader
        t.truth["failed_log"] = res.log
        if touched.steps:
            t.truth["failed_touched"] = touched.steps
        raise _TrialFailedError(f"{stage}: {res.reason}")
    return res


class _Touched:
    """Listens to an execution's step events: what touches the arm as each step begins
    (ground truth, for the reader of a failure)."""

    def __init__(self, src):
        self.src, self.steps = src, []

    def __call__(self, ev) -> None:
        if ev.kind == "progress" and ev.verb == "execute" and self.src is not None:
            contacts = self.src.world.robot_contacts()
            if contacts:
                self.steps.append({"before_step": ev.data["done"], "contacts": contacts})


def _carry_and_home(eng, src, t: Trial, picked, name: str, place: tuple[str, dict], judge):
    """Execute the grasp of ``picked`` (``_pick``), run the place verb ``place`` (planned
    again from where the arm is, timed), home; ``judge(truth) -> reason or None``."""
    from app.commands.execute import _Truth

    qr, chain = picked
    mask = qr.object.mask(len(eng.scene))
    c0, T0 = _centroid(eng, mask), src.world.object_pose(name)
    truth = _Truth(src)
    _execute(eng, t, chain[0], "grasp", src)
    t.stage = "plan place"
    t0 = time.perf_counter()
    verb, kwargs = place
    prepared = eng.submit(verb, **kwargs).result()
    t.plan_place_s.append(round(time.perf_counter() - t0, 4))
    watch = _Watch(src, name)
    eng.add_listener(watch)
    _execute(eng, t, prepared, "place", src)
    eng._listeners.remove(watch)
    T1 = src.world.object_pose(name)
    M = np.asarray(prepared.plan.meta["T_world_object_motion"])
    target = (M @ T0)[:2, 3]
    t.landing.append(_landing(prepared.plan, watch, T1, target))
    t.follow.append(_follow(eng, name, c0, T0, T1, mask))
    _execute(eng, t, eng.plan_home(), "home")
    t.truth.update(truth.report([chain[0].plan, prepared.plan], eng.config.execute))
    if verb == "plan_place":  # the scan's centre of the object, moved as the object truly was
        c1 = _truly_moved(c0, T0, T1)
        asked = np.array([kwargs["x_m"], kwargs["y_m"]])
        t.truth["point_error_m"] = round(float(np.linalg.norm(c1[:2] - asked)), 4)
    t.stage = "done"
    why = judge(t.truth)
    if why:
        raise _TrialFailedError(why)


def _upright_released_home(tr: dict) -> str | None:
    if tr.get("tilt_deg", 180.0) > TILT_TOLERANCE_DEG:
        return f"tilted {tr.get('tilt_deg')}°"
    if not tr.get("gripper_empty"):
        return "the gripper still touches something"
    if not tr.get("arm_home"):
        return "the arm is not home"
    return None


def _row_place_at(eng, src, t: Trial, args) -> None:
    rng = np.random.default_rng(1000 + t.seed)
    refused = []
    for _ in range(args.targets):
        x, y = (float(rng.uniform(*r)) for r in _WORKSPACE)
        place = ("plan_place", {"x_m": x, "y_m": y})
        try:  # the operator clicks a point; the engine refuses a bad one before any motion
            picked = _pick(eng, t, "mug", args.place_part, [place, ("plan_home", {})])
            break
        except _TrialFailedError as e:
            if t.stage != "plan":  # the query or the grasps failed: no point helps
                raise
            refused.append(f"({x:+.2f}, {y:+.2f}): {e}")
    else:
        raise _TrialFailedError(f"every clicked point was refused: {refused[:2]}")
    t.seconds["targets_refused"] = len(refused)

    def judge(tr: dict) -> str | None:
        err = tr.get("point_error_m")
        if err is None or err > XY_TOLERANCE_M:
            return f"landed {err} m from the point"
        return _upright_released_home(tr)

    _carry_and_home(eng, src, t, picked, "mug", place, judge)


def _row_place_on(eng, src, t: Trial, args) -> None:
    def judge(tr: dict) -> str | None:
        if not tr.get("on"):
            return f"the block does not rest on the pan: {tr.get('resting')}"
        return _upright_released_home(tr)

    place = ("plan_place_on", {"text": "pan"})
    picked = _pick(eng, t, "block", "", [place, ("plan_home", {})])
    _carry_and_home(eng, src, t, picked, "block", place, judge)


def _open_close(eng, src, t: Trial, args) -> None:
    t.stage = "plan open"
    _execute(eng, t, eng.plan_open_drawer(args.open_m), "open")
    opened = src.world.drawer_opening("drawer")
    t.truth["opened_m"] = round(opened, 4)
    if opened < 0.8 * args.open_m:
        raise _TrialFailedError(f"the drawer opened {opened:.3f} m of the asked {args.open_m:g} m")
    t.stage = "plan close"
    closing = eng.plan_close_drawer()
    res = _execute(eng, t, closing, "close")
    shut = src.world.drawer_opening("drawer")
    t.truth["after_close_m"] = round(shut, 4)
    t.stage = "done"
    if shut > SHUT_M:  # what ran, and where the hand really stood after it, for the reader
        t.truth["failed_plan"] = closing.description
        t.truth["failed_log"] = res.log
        t.truth["hand_after_m"] = np.round(src.world.ee_pose()[:3, 3], 4).tolist()
        raise _TrialFailedError(f"the drawer stayed {shut:.3f} m open after the push")


def _row_drawer(eng, src, t: Trial, args) -> None:
    _open_close(eng, src, t, args)


class _DrawerWatch:
    """Listens to executions: the drawer's opening after each drawer plan, the mug's
    position and the fingers' contacts after every step (truth, judges only), and after the
    place, where the mug's Gaussians are against where the mug truly went (``follow``)."""

    def __init__(self, src, eng=None, mask=None, c0=None, T0=None):
        self.src, self.openings, self.mug = src, [], []
        self.eng, self.mask, self.c0, self.T0 = eng, mask, c0, T0
        self.after_place_m: float | None = None

    def __call__(self, ev) -> None:
        res = ev.data.get("result") if ev.kind == "executed" else None
        if res is not None and res.kind == "drawer":
            self.openings.append(round(self.src.world.drawer_opening("drawer"), 4))
        if res is not None:  # where the mug is after each step, and what the fingers touch
            w = self.src.world
            at = np.round(w.object_pose("mug")[:3, 3], 4).tolist()
            self.mug.append({"step": res.kind, "mug_m": at, "fingers": sorted(w.finger_contacts())})
        if res is not None and res.kind == "place" and res.ok and self.eng is not None:
            # The engine has applied the place to its scene before it says "executed".
            truth = _truly_moved(self.c0, self.T0, self.src.world.object_pose("mug"))
            err = float(np.linalg.norm(_centroid(self.eng, self.mask) - truth))
            self.after_place_m = round(err, 4)


def _row_chain(eng, src, t: Trial, args) -> None:
    """As the operator runs it: query the mug's handle, propose, queue open -> grasp ->
    place in the drawer -> close, plan the chain once (each step from where the one before
    leaves the arm, the drawer and the hand) and approve it once."""
    t0 = time.perf_counter()
    # Home between: from where the pull leaves the arm (low, in front of the drawer) the
    # grasp's straight moves to the mug had no joint path on seed 0; from home they do.
    before = [("plan_open_drawer", {"distance_m": args.chain_open_m}), ("plan_home", {})]
    # ... and before the push: from above the drawer, the push's stand-off in front of the
    # pulled handle had no joint path on seed 0.
    then = [("plan_place_on", {"text": "drawer"}), ("plan_home", {}), ("plan_close_drawer", {})]
    # More of the proposed grasps than for a place on the table: inside the drawer, the
    # hand's housing must fit beside the mug, and a steep grasp's does not (seed 0).
    qr, _ = _pick(eng, t, "mug", "handle", then, ranks=10, before=before)
    t.seconds["plan_chain"] = round(time.perf_counter() - t0, 2)
    mask = qr.object.mask(len(eng.scene))
    c0, T0 = _centroid(eng, mask), src.world.object_pose("mug")
    watch = _DrawerWatch(src, eng, mask, c0, T0)
    eng.add_listener(watch)
    t.truth["place_at"] = [  # where the chain's place was planned to put the mug
        s.plan.meta["place_at"] for s in eng.chain.steps if "place_at" in s.plan.meta
    ]
    t.stage = "chain"
    # A motion the simulated arm never finishes would stall the whole run (the pull's
    # retreat did, once): stopped, the chain fails with the step it was on.
    stuck = threading.Timer(CHAIN_TIMEOUT_S, eng.stop_robot)
    stuck.start()
    try:
        res = eng.execute_chain(eng.chain.chain_hash)
    finally:
        stuck.cancel()
        eng._listeners.remove(watch)
    w = src.world
    t.truth["openings_m"] = watch.openings  # after the pull, after the push
    t.truth["mug_after_each"] = watch.mug
    t.truth["after_close_m"] = round(w.drawer_opening("drawer"), 4)
    t.truth["mug_rests"] = w.rests_on("mug", "drawer")
    if not res.ok:
        t.truth["failed_log"] = res.results[-1].log if res.results else None
        raise _TrialFailedError(f"chain: {res.reason}")
    # The row's figure is taken after the place, as for the other rows; the push then
    # slides the mug's Gaussians with the drawer's, which the after-push figure measures.
    after_push = _follow(eng, "mug", c0, T0, w.object_pose("mug"), mask)
    t.follow.append({
        **after_push,
        "centroid_error_m": watch.after_place_m,
        "after_push_centroid_error_m": after_push["centroid_error_m"],
    })  # fmt: skip
    t.stage = "done"
    opened = watch.openings[0] if watch.openings else 0.0
    if opened < 0.8 * args.chain_open_m:
        raise _TrialFailedError(
            f"the drawer opened {opened:.3f} m of the asked {args.chain_open_m:g} m"
        )
    below = t.truth["mug_rests"].get("below_part")
    if below != "drawer/drawer":
        raise _TrialFailedError(f"the mug is not in the drawer: it rests on {below}")
    if t.truth["after_close_m"] > SHUT_M:
        raise _TrialFailedError(f"the drawer stayed {t.truth['after_close_m']:.3f} m open")


_ROW_FNS = {
    "place_at": _row_place_at,
    "place_on": _row_place_on,
    "drawer": _row_drawer,
    "chain": _row_chain,
}


def run_row(row: str, seed: int, src, scene_dir: Path, config, args) -> Trial:
    """One row on one seed in a fresh engine on the kept world; any exception fails the
    trial with its message, not the run."""
    from app.engine import Engine, VerbRefusedError

    t = Trial(seed, row)
    t0 = time.perf_counter()
    try:
        _reset(src)
        with Engine(src, config) as eng:
            eng.scan()
            eng.load(scene_dir)
            _ROW_FNS[row](eng, src, t, args)
            t.success = True
    except (_TrialFailedError, VerbRefusedError) as e:
        t.reason = str(e)
    except Exception as e:
        t.reason = f"{t.stage} raised {type(e).__name__}: {e}"
    t.seconds["trial"] = round(time.perf_counter() - t0, 2)
    return t


def summary(trials: list[Trial], rows: tuple[str, ...]) -> dict[str, Any]:
    from app.benches.static import is_infrastructure

    out: dict[str, Any] = {}
    for row in rows:
        ts = [t for t in trials if t.row == row]
        out[row] = {**rep.rate(sum(t.success for t in ts), len(ts)), "target": TARGETS[row]}
        fails: dict[str, int] = {}
        for t in ts:
            if not t.success:
                fails[t.stage] = fails.get(t.stage, 0) + 1
        out[row]["failed_at"] = fails
        # franky-sim's UDP link timing out under a busy CPU is the harness, not the method:
        # counted in the rate, and also left out in a second one so a reader can discount it.
        clean = [t for t in ts if t.success or not is_infrastructure(t.reason)]
        out[row]["infrastructure_failures"] = len(ts) - len(clean)
        out[row]["without_infrastructure"] = rep.rate(sum(t.success for t in clean), len(clean))
    follows = [f for t in trials for f in t.follow]
    cents = [f["centroid_error_m"] for f in follows if f["centroid_error_m"] is not None]
    pushed = [
        f["after_push_centroid_error_m"] for f in follows if "after_push_centroid_error_m" in f
    ]
    ious = [f["iou"] for f in follows if f["iou"] is not None]
    out["follow_centroid"] = {
        **rep.rate(sum(c <= FOLLOW_TARGET_M for c in cents), len(cents)),
        "target_m": FOLLOW_TARGET_M,
        "error_m": rep.spread(cents),
    }
    out["follow_after_push"] = {"error_m": rep.spread(pushed), "target_m": FOLLOW_TARGET_M}
    out["follow_iou"] = {
        **rep.rate(sum(i >= IOU_TARGET for i in ious), len(ious)),
        "target": IOU_TARGET,
        "iou": rep.spread(ious),
    }
    out["plan_place_s"] = {**rep.spread([s for t in trials for s in t.plan_place_s])}
    out["plan_place_s"]["target_s"] = PLAN_TARGET_S
    return out


def table_rows(sm: dict, rows: tuple[str, ...], place_part: str = "") -> list[list[str]]:
    held = f"by its {place_part}" if place_part else "grasped whole"
    names = {
        "place_at": f"pick-and-place to a clicked point (mug {held})",
        "place_on": "place on another object (block on the pan)",
        "drawer": "drawer: open >= 80 % of asked, then close",
        "chain": "chain: open -> pick mug -> place in drawer -> close",
    }
    out = []
    for row in rows:
        r = sm[row]
        met = "–" if r["rate"] is None else ("yes" if r["rate"] >= r["target"] else "no")
        out.append([names[row], rep.fmt_rate(r), r["trials"], f">= {100 * r['target']:.0f} %", met])
        if r["infrastructure_failures"]:
            w = r["without_infrastructure"]
            out.append(
                [f"  … without {r['infrastructure_failures']} lost-connection failure(s)",
                 rep.fmt_rate(w), w["trials"], "", ""]
            )  # fmt: skip
    fc, fi, ps = sm["follow_centroid"], sm["follow_iou"], sm["plan_place_s"]
    e = fc["error_m"]
    med = "–" if not e["n"] else f"median {e['median'] * 100:.2f} cm, max {e['max'] * 100:.2f} cm"
    out.append(
        [f"scene follows: centroid <= 1 cm ({med})", rep.fmt_rate(fc), fc["trials"], "<= 1 cm", ""]
    )
    e = sm["follow_after_push"]["error_m"]
    if e["n"]:  # the chain's mug, slid shut in the drawer: not a place, reported beside it
        med = f"median {e['median'] * 100:.2f} cm, max {e['max'] * 100:.2f} cm"
        out.append([f"  … the chain's mug after the push ({med})", "", e["n"], "", ""])
    i = fi["iou"]
    med = "–" if not i["n"] else f"median {i['median']:.2f}, min {i['min']:.2f}"
    out.append(
        [f"scene follows: query IoU >= 0.85 ({med})", rep.fmt_rate(fi), fi["trials"], "", ""]
    )
    plan = "–" if not ps["n"] else f"median {ps['median']:.3f} s, p90 {ps['p90']:.3f} s"
    met = "–" if not ps["n"] else ("yes" if ps["p90"] <= PLAN_TARGET_S else "no")
    out.append(["planning a place (query + spot + reach + plan)", plan, ps["n"], "<= 0.3 s", met])
    return out


def _print(msg: str) -> None:
    print(msg, flush=True)


def run(args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from app.sources import SimSource, SimSourceConfig

    torch.set_num_threads(args.threads)
    os.environ.setdefault("MUJOCO_GL", "egl")
    n = args.seeds if args.seeds is not None else (2 if args.quick else 5)
    if n < 1:
        raise ValueError(f"--seeds {n}: need at least one arrangement")
    rows = tuple(args.rows or (QUICK_ROWS if args.quick else ROWS))
    seeds = tuple(range(args.first_seed, args.first_seed + n))
    config = _config(args)
    load0 = rep.loadavg()
    log = rep.start_jsonl(args.report / "tasks-trials.jsonl")
    lock = threading.Lock()  # the log and the terminal, shared by the seeds' threads

    def one_seed(seed: int) -> tuple[list[Trial], dict]:
        """Every row on arrangement ``seed``, in its own simulated world."""
        cfg = SimSourceConfig(seed=seed, scan_frames=args.scan_frames, front_views=args.front_views)
        src = SimSource(cfg)
        out: list[Trial] = []
        try:
            scene_dir, frames, info = _prepare(seed, args, config, src)
            kept = _KeptSource(src, frames)
            for row in rows:
                t = run_row(row, seed, kept, scene_dir, config, args)
                out.append(t)
                with lock:
                    rep.append_jsonl(log, t.to_dict())
                    ok = "OK" if t.success else "fail"
                    _print(f"  seed {seed} {row}: {ok} [{t.stage}] {t.reason or ''}")
        finally:
            src.close()
        return out, {"seed": seed, **info}

    # --jobs worlds at once: each has its own franky-sim server; a busy CPU bends its
    # real-time loop, so the load average is recorded with the figures.
    with cf.ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        done = list(pool.map(one_seed, seeds))
    trials = [t for ts, _ in done for t in ts]
    builds = [b for _, b in done]
    sm = summary(trials, rows)
    load1 = rep.loadavg()
    head = ["row", "success (Wilson 95 %)", "n", "target", "met"]
    md = (
        f"# Tasks (franky-sim), features: {FEATURES}\n\n"
        f"seeds {list(seeds)} (settings tried on {list(TUNED_ON)}), {args.scan_frames} wrist "
        f"frames + {args.front_views} front views, {args.iterations} iterations; load "
        f"{' '.join(load0)} -> {' '.join(load1)}\n\n"
        + rep.markdown_table(head, table_rows(sm, rows, args.place_part))
    )
    args.report.mkdir(parents=True, exist_ok=True)
    rep.write_markdown(args.report / "tasks.md", md)
    _print(md)
    return {
        "feature_source": FEATURES,
        "seeds": list(seeds),
        "tuned_on": list(TUNED_ON),
        "settings": {
            "rows": list(rows),
            "scan_frames": args.scan_frames,
            "front_views": args.front_views,
            "iterations": args.iterations,
            "open_m": args.open_m,
            "place_part": args.place_part,
            "chain_open_m": args.chain_open_m,
            "quick": bool(args.quick),
            "jobs": args.jobs,
        },
        "load_start": load0,
        "load_end": load1,
        "rows": {r: sm[r] for r in rows},
        "follow_centroid": sm["follow_centroid"],
        "follow_after_push": sm["follow_after_push"],
        "follow_iou": sm["follow_iou"],
        "plan_place_s": sm["plan_place_s"],
        "builds": builds,
        "trials": [t.to_dict() for t in trials],
        "report": str(args.report / "tasks.md"),
    }
