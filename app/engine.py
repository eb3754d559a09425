"""The engine: one object that owns the session's state and runs the operator's verbs.

Verbs: :meth:`Engine.scan`, :meth:`~Engine.build`, :meth:`~Engine.query`,
:meth:`~Engine.propose_grasps`, :meth:`~Engine.plan_grasp`, :meth:`~Engine.execute`
(approved plans only), :meth:`~Engine.track_start` / :meth:`~Engine.track_stop`,
:meth:`~Engine.refine`, :meth:`~Engine.save` / :meth:`~Engine.load`; after a grasp, the
task verbs :meth:`~Engine.plan_place`, :meth:`~Engine.plan_place_on`,
:meth:`~Engine.plan_put_back`, :meth:`~Engine.plan_release`, :meth:`~Engine.plan_home`,
:meth:`~Engine.plan_open_drawer` / :meth:`~Engine.plan_close_drawer`. Each ``plan_*``
verb only prepares a plan; it runs through :meth:`~Engine.execute` like a grasp.
:meth:`~Engine.plan_chain` plans several, each from where the one before ends (a
:class:`PreparedChain`); :meth:`~Engine.execute_chain` runs them on one approval of the
chain's hash, stopping at the first that fails, or each is approved on its own.

The hand: the engine knows what the hand holds (``EngineState.hand``), from what each
executed plan did. A grasp (or a drawer) is refused while it holds something; a place,
put-back or release while it holds nothing. After a place or put-back, the held object's
Gaussians move by the motion the plan gave the object.

Every verb runs on the engine's one worker thread. :meth:`Engine.submit` queues a verb and
returns a future at once (what UI callbacks call); the verb methods are the same call plus a
wait, for scripts. A verb that cannot run now (no scene yet, a motion already queued,
tracking while building) raises :class:`VerbRefusedError` from ``submit`` with the reason, before
anything is queued. Long verbs report progress through events and stop at the next progress
report after :meth:`Engine.cancel`.

Tracking is the one continuous activity: it runs on its own thread, reads the source's live
cameras and drives a :class:`app.tracking.TrackingSession`, which moves the tracked object's
Gaussians in place under the scene lock; verbs that would rebuild or move the robot refuse
while it runs.

Safety: the engine moves the robot only in :meth:`execute`, and only for the plan it
prepared last, when the caller names that plan's hash (what the operator saw) — the
approval gate then issues and checks the token. Every change of the scene (build, load,
tracked motion, refine, an execution) bumps the scene version, which makes earlier
approvals and prepared plans stale.

Nothing here prints: listeners get :class:`Event` values (``add_listener``).
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.drawer_spot import DrawerSpotConfig
from app.follow import FollowConfig
from app.motion_preview import PreviewConfig
from app.place import PlaceConfig
from grasp import SCENE_GRASP_CONFIG, GraspConfig, GraspResult
from robot_io.camera import NoFrameError
from robot_io.execute import ExecuteConfig, ExecutionResult
from robot_io.frame import Frame
from robot_io.plans import Plan, PlanConfig
from splat.config import SplatConfig
from splat.query import QueryConfig, Selection
from splat.scene import GaussianScene
from splat.scene_objects import listed
from track.config import TrackConfig

if TYPE_CHECKING:
    from app.sources import Source, TableInfo
    from app.tracking import TrackingSession

log = logging.getLogger(__name__)


# ---------------------------------------------------------------------------- config
@dataclass(frozen=True)
class AppConfig:
    """Every stage's configuration, gathered (docs/architecture.md); the CLI exposes the
    fields."""

    splat: SplatConfig = field(
        default_factory=SplatConfig
    )  # Gaussian initialisation and optimisation
    # "auto": sim-labels when the frames carry simulator labels, else none; sim | maskclip | none
    features: str = "auto"
    lambda_part: float | None = None  # part-loss weight; None: FeatureConfig's default
    lift_features: bool = True  # fit latents to features lifted from the views (FeatureConfig.lift)
    query: QueryConfig = field(default_factory=QueryConfig)  # text -> selection
    # Antipodal sampler, with the settings for rendered Gaussian surfaces (grasp.scene_grasps).
    grasp: GraspConfig = field(default_factory=lambda: SCENE_GRASP_CONFIG)
    plan: PlanConfig = field(default_factory=PlanConfig)  # pre-grasp, lift and hold of grasp plans
    execute: ExecuteConfig = field(
        default_factory=ExecuteConfig
    )  # success criterion of an execution
    track: TrackConfig = field(default_factory=TrackConfig)  # point tracker and rigid solve
    device: str = "cpu"  # torch device of the scene ("cuda" uses gsplat)
    seed: int = 0  # seed of the build
    preview_every: int = 100  # optimisation iterations between live scene previews (0: none)
    track_rate_hz: float = 15.0  # most tracking steps per second [Hz]
    # At proposal time, grasps are reach-checked best first until one is reachable, at most
    # this many; unreachable ones before it are dropped, so the top proposal is one the arm
    # can execute (the others are checked when picked).
    reach_check_top: int = 10
    place: PlaceConfig = field(default_factory=PlaceConfig)  # how free a place spot must be
    # Drawer handles are grasped from in front: grasps approaching within this angle of the
    # handle's normal (pointing into the drawer) [deg]
    drawer_approach_deg: float = 30.0
    max_drawer_m: float = 0.30  # longest pull or push a drawer verb plans [m]
    # The unseen inside of a drawer this engine opened, where a place into it goes
    drawer_spot: DrawerSpotConfig = field(default_factory=DrawerSpotConfig)
    # Held Gaussians ride with the hand, a drawer's slide, a put-down object is looked at
    follow: FollowConfig = field(default_factory=FollowConfig)
    # Each plan shown is posed step by step; steps nearer other Gaussians than its margin
    preview: PreviewConfig = field(default_factory=PreviewConfig)


def feature_config(config: AppConfig) -> Any:
    """The :class:`splat.features.FeatureConfig` a build with ``config`` uses."""
    from splat.features import FeatureConfig

    fcfg = FeatureConfig(lift=config.lift_features)
    if config.lambda_part is not None:
        fcfg = replace(fcfg, lambda_part=config.lambda_part)
    return fcfg


class VerbRefusedError(RuntimeError):
    """A verb cannot run now; the message says why and what to do instead."""


class VerbCancelledError(RuntimeError):
    """A long verb was cancelled by :meth:`Engine.cancel`."""


@dataclass(frozen=True)
class Event:
    """What listeners hear. ``kind``: started, progress, finished, failed (``error``: the
    exception's class name), cancelled, scene, selection, grasps, plan, approved (the gate
    issued the approval of ``plan_hash``, just before its motion), executed, track, log."""

    kind: str
    verb: str | None = None
    message: str = ""
    data: dict = field(default_factory=dict)
    stamp: float = field(default_factory=time.time)


@dataclass(frozen=True)
class QueryResult:
    """An object selection and, when a part was asked, the part within it."""

    object_text: str
    part_text: str
    object: Selection
    part: Selection | None
    negatives: tuple[str, ...]
    scene_version: str

    @property
    def target(self) -> Selection:
        """What grasps go on: the part when one was asked, else the object."""
        return self.part if self.part is not None else self.object

    @property
    def reason(self) -> str | None:
        if self.object.ambiguous:  # "2 instances of 'mug': choose one"
            return self.object.reason
        if self.object.empty:
            return f"object {self.object_text!r}: {self.object.reason}"
        if self.part is not None and self.part.empty:
            return f"part {self.part_text!r} of {self.object_text!r}: {self.part.reason}"
        return None

    def summary(self) -> dict:
        out = {
            "object": self.object_text,
            "part": self.part_text,
            "object_count": len(self.object),
            "part_count": None if self.part is None else len(self.part),
            "seconds": round(
                self.object.seconds + (self.part.seconds if self.part is not None else 0.0), 4
            ),
        }
        if len(self.object.instances) > 1:
            out["instances"] = [i.summary() for i in self.object.instances]
            out["instance"] = self.object.info.get("instance")
        if self.reason:
            out["reason"] = self.reason
            empty = self.object if self.object.empty else self.part
            if empty is not None and empty.info.get("stage"):  # the stage, the value to try
                tip = empty.info.get("suggestion")
                out["stage"] = empty.info["stage"]
                out["suggestion"] = None if tip is None else tip.to_dict()
        return out


@dataclass(frozen=True)
class PreparedPlan:
    """A plan shown to the operator; executing it needs its ``plan_hash``."""

    plan: Plan
    plan_hash: str
    grasp_index: int
    scene_version: str
    description: str
    preview: Any = None  # app.motion_preview.MotionPreview from the arm's joints when planned
    preview_note: str = ""  # why there is no preview ("" when there is one)


def chain_hash(plan_hashes: Sequence[str]) -> str:
    """The hash that names a chain: its plans' hashes, in order (one approval covers them)."""
    import hashlib

    return hashlib.sha256("+".join(plan_hashes).encode()).hexdigest()


@dataclass(frozen=True)
class PreparedChain:
    """A chain of plans shown to the operator (:meth:`Engine.plan_chain`): one approval of
    ``chain_hash`` runs them in order (:meth:`Engine.execute_chain`), or each step is
    approved on its own as the prepared plan (``next_step`` becomes it after each)."""

    steps: tuple[PreparedPlan, ...]
    verbs: tuple[str, ...]  # each step's plan_* verb
    chain_hash: str
    # The scene version the next step must find: the one planned on, then the one each of
    # the chain's own steps left; any other change makes the chain stale.
    scene_version: str
    query: Any = None  # the QueryResult planned with (a grasp step's object and Gaussians)
    done: int = 0  # steps executed, each successfully
    failed: dict | None = None  # {"step": 1-based, "kind", "reason"} of the step that failed

    @property
    def finished(self) -> bool:
        return self.failed is not None or self.done == len(self.steps)

    @property
    def next_step(self) -> PreparedPlan | None:
        return None if self.finished else self.steps[self.done]

    def summary(self) -> dict:
        return {
            "chain_hash": self.chain_hash,
            "steps": [
                {"verb": v, "kind": p.plan.kind, "plan_hash": p.plan_hash}
                for v, p in zip(self.verbs, self.steps, strict=True)
            ],
            "done": self.done,
            "failed": self.failed,
        }


@dataclass(frozen=True)
class ChainResult:
    """What :meth:`Engine.execute_chain` ran: one result per step that ran, in order."""

    ok: bool  # every step ran and succeeded
    chain_hash: str
    first_step: int  # 1-based number of the first step this run executed
    results: tuple[ExecutionResult, ...]
    failed_step: int | None = None  # 1-based; None when none failed
    reason: str | None = None  # "step 3 (place): ..." when one failed or was refused

    def to_dict(self) -> dict:
        return {
            "ok": self.ok,
            "chain_hash": self.chain_hash,
            "first_step": self.first_step,
            "executions": [r.to_dict() for r in self.results],
            "failed_step": self.failed_step,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class EngineState:
    """A snapshot for views (any thread)."""

    source: str
    busy: str | None
    queued: tuple[str, ...]
    progress: tuple[str, int, int] | None
    frames: int
    gaussians: int
    scene_version: str
    query: dict | None
    grasps: int
    grasp_reason: str | None
    plan_hash: str | None
    executing: bool
    last_execution: dict | None
    tracking: bool
    track: dict | None
    status: str
    error: str | None
    has_robot: bool
    has_features: bool
    # What the hand holds: {"holding": the operator's name of it or None, "since": time.time()
    # of the grasp or None, "grasp_plan": the hash of the plan that grasped it or None}
    hand: dict = field(default_factory=lambda: dict(_EMPTY_HAND))
    chain: dict | None = None  # the planned chain (PreparedChain.summary) or None


_EMPTY_HAND = {"holding": None, "since": None, "grasp_plan": None}


@dataclass(frozen=True)
class Held:
    """What the hand holds, as the engine knows it from the plans it executed."""

    name: str  # the operator's words for it ("mug", "drawer handle")
    since: float  # time.time() of the grasp
    grasp_plan: str  # hash of the plan that closed the hand on it
    T_world_grasp: np.ndarray  # [4, 4] where the hand closed on it (the object where it stood)
    mask: Any = None  # bool [N] torch: its Gaussians (the object selection at grasp time)
    # [4, 4] the motion that puts it back where it was before it was moved (a tracked
    # move before the grasp); identity: where it was grasped
    T_world_back: np.ndarray = field(default_factory=lambda: np.eye(4))
    # [4, 4] the motion its Gaussians rode with the hand since the grasp (world -> world)
    T_moved: np.ndarray = field(default_factory=lambda: np.eye(4))

    def as_dict(self) -> dict:
        return {"holding": self.name, "since": self.since, "grasp_plan": self.grasp_plan}


@dataclass(frozen=True)
class PlanStart:
    """Where a plan starts: the arm's joints and hand pose, and what the hand holds."""

    q: np.ndarray | None  # [7] [rad]; None without a robot
    T_base_ee: np.ndarray | None  # [4, 4]
    held: Held | None
    drawer: dict | None = None  # the drawer opened last (grasp, width, normal, opening)


_GRASPING = {"plan_grasp", "plan_open_drawer", "plan_close_drawer"}
_NEEDS_HELD = {"plan_place", "plan_place_on", "plan_put_back", "plan_release"}
_NEEDS_ROBOT = {
    "plan_put_back",
    "plan_release",
    "plan_home",
    "plan_open_drawer",
    "plan_close_drawer",
}


_MOTIONS = ("execute", "execute_chain")  # the verbs that move the robot, one at a time
_EXCLUSIVE_WITH_TRACKING = {"scan", "build", "load", "refine", *_MOTIONS}
_NEEDS_SCENE = {
    "adopt_plan",
    "query",
    "propose_grasps",
    "plan_grasp",
    "refine",
    "save",
    "track_start",
    "propose_objects",
    "select_proposal",
    "plan_place",
    "plan_place_on",
    "plan_open_drawer",
    "plan_chain",
}


class Engine:
    """Owns the frames, the scene, the selection, grasps, plans, the robot and the tracker."""

    def __init__(
        self,
        source: Source,
        config: AppConfig = AppConfig(),
        *,
        feature_source: Any = None,  # splat.features.FeatureSource; None: from config.features
        listeners: Sequence[Callable[[Event], None]] = (),
    ):
        from robot_io.approval import ApprovalGate

        self.source = source
        self.config = config
        self._feature_source = feature_source
        self._listeners: list[Callable[[Event], None]] = list(listeners)
        self._pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="engine-worker")
        self._lock = threading.RLock()  # engine state
        self.scene_lock = threading.RLock()  # the Gaussians (tracker and verbs)
        self._cancel = threading.Event()
        self._pending: list[str] = []
        self._busy: str | None = None
        self._progress: tuple[str, int, int] | None = None
        self._status = "idle"
        self._error: str | None = None
        self._version = 0
        self._changed_why = ""  # what made the scene's version change last
        self._stale_plan: str | None = None  # why the plan shown went stale, until the next
        self.gate = ApprovalGate(self._version)
        self.frames: list[Frame] = []
        self.scene: GaussianScene | None = None
        self.build_report: dict | None = None
        self.query_result: QueryResult | None = None
        self.grasps: GraspResult | None = None
        self.prepared: PreparedPlan | None = None
        self.last_execution: ExecutionResult | None = None
        self._executor = None
        self._used_tokens: set[str] = set()
        self._query_engine = None
        self._track: TrackingSession | None = None  # the last tracking session
        self._track_thread: threading.Thread | None = None
        self._track_stop = threading.Event()
        self.proposals: list[Selection] = []
        self.held: Held | None = None  # what the hand holds
        self.chain: PreparedChain | None = None  # the chain planned last (plan_chain)
        # The last drawer this engine opened: grasp, width, normal, opening (close pushes it)
        self._drawer: dict | None = None
        # The Gaussians each planned pull slides (drawer front and handle), by plan hash
        self._slide_masks: dict[str, Any] = {}
        self._ride_T = np.eye(4)  # the running ride's motion applied so far (HandRider.T_total)
        # (mask, motion, what) of the last object or drawer the robot moved, to re-optimise
        self._moved_region: tuple[Any, np.ndarray, str] | None = None
        self._closed = False

    # ------------------------------------------------------------------ listeners
    def add_listener(self, fn: Callable[[Event], None]) -> None:
        self._listeners.append(fn)

    def _emit(self, kind: str, verb: str | None = None, message: str = "", **data: Any) -> None:
        ev = Event(kind, verb, message, data)
        for fn in list(self._listeners):
            try:
                fn(ev)
            except Exception:  # a broken view must not break the engine
                log.exception("engine listener failed on %s", kind)

    # ------------------------------------------------------------------ state
    @property
    def scene_version(self) -> str:
        return self.gate.scene_version

    def _scene_changed(self, why: str) -> None:
        """Every approval and prepared plan is stale from now on."""
        with self._lock:
            self._version += 1
            self._changed_why = why
            if self.prepared is not None:
                self._stale_plan = why
            self.gate.scene_changed(self._version)
            self.prepared = None
            self._query_engine = None
        self._emit("log", message=f"scene version {self._version}: {why}")

    def state(self) -> EngineState:
        with self._lock:
            q = self.query_result
            g = self.grasps
            return EngineState(
                source=self.source.description,
                busy=self._busy,
                queued=tuple(self._pending),
                progress=self._progress,
                frames=len(self.frames),
                gaussians=0 if self.scene is None else len(self.scene),
                scene_version=self.scene_version,
                query=None if q is None else q.summary(),
                grasps=0 if g is None else len(g.grasps),
                grasp_reason=None if g is None else g.reason,
                plan_hash=None if self.prepared is None else self.prepared.plan_hash,
                executing=self._motion_queued(),
                last_execution=None
                if self.last_execution is None
                else self.last_execution.to_dict(),
                tracking=self.tracking,
                track=None if self._track is None else self._track.info.as_dict(),
                status=self._status,
                error=self._error,
                has_robot=self.source.robot is not None,
                has_features=self.scene is not None and self.scene.decoder is not None,
                hand=dict(_EMPTY_HAND) if self.held is None else self.held.as_dict(),
                chain=None if self.chain is None else self.chain.summary(),
            )

    def _motion_queued(self) -> bool:
        return any(v in _MOTIONS for v in (self._busy, *self._pending))

    @property
    def table(self) -> TableInfo | None:
        """The support surface, when the source knows it (views draw it)."""
        return self.source.table

    @property
    def movable_objects(self) -> tuple[str, ...]:
        """The objects ``move_object`` can move: the simulated ones; () elsewhere."""
        return self.source.object_names if self.source.move_object is not None else ()

    @property
    def tracking(self) -> bool:
        t = self._track_thread
        return t is not None and t.is_alive()

    # ------------------------------------------------------------------ submission
    def submit(self, verb: str, **kwargs: Any) -> cf.Future:
        """Queue ``verb`` on the worker; raises :class:`VerbRefusedError` when it cannot run now."""
        fn = getattr(self, f"_do_{verb}", None)
        if fn is None:
            raise VerbRefusedError(f"unknown verb {verb!r}")
        with self._lock:
            self._refuse_if_not_now(verb, kwargs)
            self._pending.append(verb)
        try:
            return self._pool.submit(self._run, verb, fn, kwargs)
        except RuntimeError as e:  # the pool is shut down
            with self._lock:
                self._pending.remove(verb)
            raise VerbRefusedError(f"{verb}: the engine is closed") from e

    def _refuse_if_not_now(self, verb: str, kwargs: dict) -> None:
        if self._closed:
            raise VerbRefusedError(f"{verb}: the engine is closed")
        if verb in _EXCLUSIVE_WITH_TRACKING and self.tracking:
            raise VerbRefusedError(f"{verb}: tracking is running; stop tracking first")
        if (
            verb in _NEEDS_SCENE
            and self.scene is None
            and "build"
            not in [
                *self._pending,
                self._busy,
            ]
        ):
            raise VerbRefusedError(f"{verb}: there is no scene yet; scan and build (or load) first")
        if verb == "build" and not self.frames and "scan" not in [*self._pending, self._busy]:
            raise VerbRefusedError("build: no frames yet; scan first")
        if verb in _MOTIONS:
            if self.source.robot is None:
                raise VerbRefusedError(f"{verb}: {self.source.description} has no robot")
            if self._motion_queued():
                raise VerbRefusedError(f"{verb}: a motion is already queued or running")
        if verb == "execute":
            # Checked again on the worker: a plan queued before this approval may replace it.
            _check_approved_plan(self.prepared, kwargs.get("plan_hash"))
        if verb == "execute_chain":
            self._check_chain(kwargs.get("chain_hash"), kwargs.get("from_step"))
        why = _hand_refusal(verb, self.held)
        if why:
            raise VerbRefusedError(why)
        if verb in _NEEDS_ROBOT and self.source.robot is None:
            raise VerbRefusedError(f"{verb}: {self.source.description} has no robot")
        if verb == "track_start" and self.tracking:
            raise VerbRefusedError("track_start: already tracking")
        if verb == "track_start" and self._busy in ("build", "scan", "refine"):
            raise VerbRefusedError(f"track_start: wait until {self._busy} finishes")
        if verb in ("scan", "build") and verb in [*self._pending, self._busy]:
            raise VerbRefusedError(f"{verb}: already queued or running")

    def _run(self, verb: str, fn: Callable, kwargs: dict) -> Any:
        with self._lock:
            self._pending.remove(verb)
            self._busy = verb
            self._progress = None
            self._status = f"{verb}…"
            self._error = None
        self._cancel.clear()
        self._emit("started", verb, f"{verb} started")
        try:
            result = fn(**kwargs)
        except VerbCancelledError:
            with self._lock:
                self._status = f"{verb} cancelled"
            self._emit("cancelled", verb, f"{verb} cancelled")
            raise
        except Exception as e:
            msg = f"{verb} failed: {type(e).__name__}: {e}"
            with self._lock:
                self._status, self._error = msg, msg
            self._emit("failed", verb, msg, error=type(e).__name__)
            raise
        finally:
            with self._lock:
                self._busy = None
                self._progress = None
        with self._lock:
            self._status = _done_message(verb, result)
        self._emit("finished", verb, self._status)
        return result

    def _call(self, verb: str, **kwargs: Any) -> Any:
        return self.submit(verb, **kwargs).result()

    def cancel(self) -> None:
        """Ask the running long verb to stop at its next progress report; drop queued ones."""
        self._cancel.set()

    def _progress_fn(self, verb: str) -> Callable[[str, int, int], None]:
        def report(stage: str, done: int, total: int) -> None:
            if self._cancel.is_set():
                raise VerbCancelledError(f"{verb} cancelled")
            with self._lock:
                self._progress = (stage, int(done), int(total))
                self._status = f"{stage} {done}/{total}"
            self._emit(
                "progress", verb, f"{stage} {done}/{total}", stage=stage, done=done, total=total
            )

        return report

    # ------------------------------------------------------------------ public verbs
    def scan(self) -> list[Frame]:
        return self._call("scan")

    def build(self) -> GaussianScene:
        return self._call("build")

    def query(
        self,
        object: str,
        part: str = "",
        negatives: Sequence[str] = (),
        instance: int | None = None,
    ) -> QueryResult:
        """Select ``object`` (and ``part`` in it). When the object text matches several
        instances, none is selected unless ``instance`` names one (0 = the best ranked);
        the result lists them all."""
        return self._call(
            "query", object=object, part=part, negatives=tuple(negatives), instance=instance
        )

    def propose_grasps(self) -> GraspResult:
        return self._call("propose_grasps")

    def plan_grasp(self, index: int = 0) -> PreparedPlan:
        return self._call("plan_grasp", index=index)

    def execute(self, plan_hash: str) -> ExecutionResult:
        return self._call("execute", plan_hash=plan_hash)

    def plan_place(self, x_m: float, y_m: float, yaw_deg: float | None = None) -> PreparedPlan:
        """Put the held object down with its centre at table point ``(x_m, y_m)`` (world),
        turned ``yaw_deg`` about the vertical (None: as it is held)."""
        return self._call("plan_place", x_m=x_m, y_m=y_m, yaw_deg=yaw_deg)

    def plan_place_on(self, text: str, yaw_deg: float | None = None) -> PreparedPlan:
        """Put the held object on (or in) what ``text`` selects ("pan", "drawer"): a free,
        flat spot within its footprint, at the height of its top (``app.place.spot_on``).
        The query leaves the operator's selection as it is."""
        return self._call("plan_place_on", text=text, yaw_deg=yaw_deg)

    def plan_put_back(self) -> PreparedPlan:
        """Put the held object back where it was before it was moved and grasped."""
        return self._call("plan_put_back")

    def plan_release(self) -> PreparedPlan:
        """Open the hand where it is and back off along the approach."""
        return self._call("plan_release")

    def plan_home(self) -> PreparedPlan:
        """Rise clear, then a joint-space move to the robot's home pose."""
        return self._call("plan_home")

    def plan_open_drawer(
        self, distance_m: float = 0.12, object: str = "drawer", part: str = "handle"
    ) -> PreparedPlan:
        """Query the drawer's handle, grasp it, pull ``distance_m`` along its normal, let go."""
        return self._call("plan_open_drawer", distance_m=distance_m, object=object, part=part)

    def plan_close_drawer(self) -> PreparedPlan:
        """Push the drawer this engine opened back by its opening."""
        return self._call("plan_close_drawer")

    def plan_chain(self, steps: Sequence[tuple[str, dict]]) -> list[PreparedPlan]:
        """Plan ``steps`` (``(verb, kwargs)`` of the plan_* verbs) one after the other, each
        from where the one before ends; they become :attr:`chain` (approved as a whole with
        :meth:`execute_chain`), and the first becomes the prepared plan (approved alone with
        :meth:`execute`; after it runs, the next step is prepared)."""
        return self._call("plan_chain", steps=[(v, dict(k)) for v, k in steps])

    def execute_chain(self, chain_hash: str, from_step: int | None = None) -> ChainResult:
        """Approve and run the planned chain named by ``chain_hash`` from its next step
        (``from_step``, 0-based: refused unless it is that step; None: whichever it is),
        in order, stopping at the first step that fails."""
        return self._call("execute_chain", chain_hash=chain_hash, from_step=from_step)

    def refine(self) -> dict:
        return self._call("refine")

    def save(self, path: str | Path) -> Path:
        return self._call("save", path=str(path))

    def load(self, path: str | Path) -> GaussianScene:
        return self._call("load", path=str(path))

    def track_start(self) -> dict:
        return self._call("track_start")

    def track_stop(self) -> dict | None:
        """Stop tracking (not queued: it must work while the worker is busy); the track info
        then. A step or the last search can outlast the join: the final info is
        ``state().track`` once ``tracking`` is false."""
        self._track_stop.set()
        t = self._track_thread
        if t is not None and t is not threading.current_thread():
            t.join(5.0)
        return None if self._track is None else self._track.info.as_dict()

    def stop_robot(self) -> None:
        """Stop a running motion now (not queued)."""
        ex = self._executor
        if ex is not None:
            ex.abort()

    def close(self) -> None:
        """Stop tracking and motions, finish the worker, close the source."""
        self._closed = True
        self.cancel()
        self.track_stop()
        self.stop_robot()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.source.close()

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ verb bodies
    def _do_scan(self) -> list[Frame]:
        frames = self.source.scan(progress=self._progress_fn("scan"))
        if not frames:
            raise RuntimeError(f"{self.source.description}: the scan returned no frames")
        with self._lock:
            self.frames = list(frames)
        self._emit("scene", "scan", f"{len(frames)} frames", frames=len(frames))
        return frames

    def _feature_backend(self) -> Any:
        if self._feature_source is not None:
            return self._feature_source
        from splat.features import make_feature_source, resolve_backend

        return make_feature_source(resolve_backend(self.config.features, self.frames))

    def _do_build(self) -> GaussianScene:
        from splat.build import build_scene

        frames = list(self.frames)
        source = self._feature_backend()
        fcfg = feature_config(self.config)
        report = self._progress_fn("build")
        live: dict[str, GaussianScene] = {}
        every = self.config.preview_every

        def progress(stage: str, done: int, total: int) -> None:
            report(stage, done, total)
            if every and stage == "optimise" and done % every == 0 and "scene" in live:
                self._emit("scene", "build", f"preview {done}/{total}", preview=live["scene"])

        splat = self.config.splat
        if len(frames) == 1 and splat.heldout_every:
            # One view cannot be both trained on and held out; the operator wants the scene,
            # so it trains on it unevaluated (the report's held-out views are 0).
            splat = replace(splat, heldout_every=0)
        result = build_scene(
            frames,
            splat,
            device=self.config.device,
            seed=self.config.seed,
            progress=progress,
            features=source,
            feature_config=fcfg,
            feature_cache=None,
            on_scene=lambda s: live.__setitem__("scene", s),
        )
        spec = self.source.spec
        if spec is not None:  # the simulated world this scene shows (execute/serve reload it)
            result.scene.metadata["sim_spec"] = spec.to_json()
        with self.scene_lock:
            self.scene = result.scene
            self.build_report = result.report
        self._reset_selection()
        self._scene_changed("built")
        self._warm_query()
        self._emit("scene", "build", "built", report=result.report)
        return result.scene

    def _reset_selection(self) -> None:
        with self._lock:
            self.query_result = None
            self.grasps = None
            self.prepared = None
        self._emit("selection", None, "cleared", result=None)
        self._emit("grasps", None, "cleared", result=None)

    def _warm_query(self) -> None:
        """Text model, decoded features, the CPU rasteriser (the grasp sampler renders the
        part) and the sampler's compiled loops ready before the operator's first query; a
        scene without features is left alone (its query says why it cannot run)."""
        from grasp.sampler import warm_up as warm_grasps
        from splat.query import QueryError
        from splat.raster import warm_up

        try:
            with self.scene_lock:
                self._query_obj().warm_up()
        except QueryError:
            pass
        warm_up()
        warm_grasps()

    def _query_obj(self):
        from splat.query import SceneQuery

        with self._lock:
            if self._query_engine is None or self._query_engine.scene is not self.scene:
                self._query_engine = SceneQuery(self.scene, config=self.config.query)
            return self._query_engine

    def _do_query(
        self,
        object: str,
        part: str = "",
        negatives: tuple[str, ...] = (),
        thresholds: tuple[float, float] | None = None,  # object, part; None: the config's
        instance: int | None = None,
    ) -> QueryResult:
        object, part = (object or "").strip(), (part or "").strip()
        if not object:
            raise ValueError("query: the object text is empty; type what to grasp (e.g. mug)")
        with self.scene_lock:
            q = self._query_obj()
            cfg = self.config.query
            if thresholds is not None:
                cfg = replace(cfg, object_threshold=thresholds[0], part_threshold=thresholds[1])
            q.config = cfg
            obj = q.object(object, negatives, instance)
            part_sel = q.part(part, obj, negatives) if part and not obj.empty else None
            if part and obj.empty:
                part_sel = Selection.nothing("no object selected", text=part, level="part")
            if not obj.empty:  # the instance the operator picked joins the object list
                s = self.scene
                s.objects = listed(s.objects, obj.indices, object, s.means)
        result = QueryResult(object, part, obj, part_sel, tuple(negatives), self.scene_version)
        with self._lock:
            self.query_result = result
            self.grasps = None
            self.prepared = None
        self._emit("selection", "query", result.reason or "selected", result=result)
        self._emit("grasps", None, "cleared", result=None)
        return result

    def _do_propose_grasps(self) -> GraspResult:
        qr = self.query_result
        if qr is None:
            raise VerbRefusedError("propose_grasps: query an object (and part) first")
        if qr.scene_version != self.scene_version:
            raise VerbRefusedError(
                f"propose_grasps: the scene changed since the query ({self._changed_why}); "
                "query again"
            )
        target = qr.target
        if target.empty:  # the query's stage and suggestion (the object's, when it is empty)
            sel = qr.object if qr.object.empty else target
            result = GraspResult(
                [],
                reason=f"query: {qr.reason}",
                stage=f"query: {sel.info.get('stage') or 'instances'}",
                suggestion=sel.info.get("suggestion"),
            )
        else:
            result = self._reachable_first(self._grasps_on(target, qr.object))
        with self._lock:
            self.grasps = result
            self.prepared = None
        self._emit(
            "grasps",
            "propose_grasps",
            result.reason or f"{len(result.grasps)} grasps",
            result=result,
        )
        return result

    def _grasps_on(
        self, target: Selection, obj: Selection, config: GraspConfig | None = None
    ) -> GraspResult:
        from grasp import propose_on_scene

        table = self.source.table
        cams = np.array([f.T_world_cam[:3, 3] for f in self.frames]) if self.frames else None
        with self.scene_lock:
            return propose_on_scene(
                self.scene,
                target.indices.cpu().numpy(),
                object_indices=obj.indices.cpu().numpy(),
                camera_positions=cams,
                table_plane=None if table is None else table.plane,
                config=self.config.grasp if config is None else config,
            )

    def _make_plan(
        self, index: int, grasps: GraspResult, T_world_grasp: np.ndarray | None = None
    ) -> Plan:
        from robot_io.plans import grasp_plan

        grasp = grasps.grasps[index]
        qr = self.query_result
        target = qr.object_text if qr else ""
        mask = qr.object.mask(len(self.scene)) if qr and self.scene is not None else None
        return grasp_plan(
            grasp.T_world_grasp if T_world_grasp is None else T_world_grasp,
            min(grasp.width_m, self.config.plan.open_width_m),
            self.source.T_world_base,
            self.config.plan,
            target=self._object_name(target, mask),
            meta={
                # What was asked and found, not how long it took: the plan's hash covers its
                # meta, and the same grasp planned again must hash the same.
                "query": _without_time(self.query_result.summary()) if self.query_result else {},
                "grasp": index,
                "score": round(float(grasp.score), 6),
            },
        )

    def _reachable_plan(
        self, index: int, grasps: GraspResult, robot: Any, start: PlanStart | None = None
    ) -> tuple[Plan, np.ndarray]:
        """Grasp ``index``'s plan, or its 180° twin's when only that one is reachable, and
        the grasp pose it uses (from ``start``; None: where the arm is now)."""
        from robot_io.reach import reachable_plan

        start = self._start_now() if start is None else start
        return reachable_plan(
            self._executor_for(robot).reach,
            lambda T: self._make_plan(index, grasps, T),
            grasps.grasps[index].T_world_grasp,
            start.q,
            start.T_base_ee,
        )

    def _reachable_first(self, result: GraspResult) -> GraspResult:
        """Drop the top grasps whose plans the arm cannot execute (no robot: unchanged)."""
        from dataclasses import replace as dc_replace

        from robot_io.reach import PlanRefusedError

        robot = self.source.robot
        n = min(len(result.grasps), self.config.reach_check_top)
        if robot is None or n == 0:
            return result
        t0 = time.perf_counter()
        keep, first_refusal = [], None
        checked = 0
        kinds: dict[str, int] = {}
        for k in range(n):
            checked += 1
            try:
                _, T_used = self._reachable_plan(k, result, robot)
            except PlanRefusedError as e:
                first_refusal = first_refusal or str(e)
                kinds[e.kind] = kinds.get(e.kind, 0) + 1
                continue
            g = result.grasps[k]
            if T_used is not g.T_world_grasp:  # the twin: shown and planned as it will run
                g = dc_replace(g, T_world_grasp=T_used, contacts=g.contacts[::-1].copy())
            keep.append(g)
            break
        grasps = keep + list(result.grasps[checked:])
        counts = {
            **result.counts,
            "unreachable_dropped": checked - len(keep),
            **{f"unreachable_{kind}": c for kind, c in kinds.items()},
        }
        timings = {**result.timings, "reach": time.perf_counter() - t0}
        if grasps:
            return dc_replace(result, grasps=grasps, counts=counts, timings=timings)
        reason = self._unreachable_why(result.grasps[:n], kinds, first_refusal)
        return dc_replace(
            result, grasps=[], reason=reason, counts=counts, timings=timings, stage="reach"
        )

    def _unreachable_why(self, grasps: Sequence[Any], kinds: dict[str, int], first: Any) -> str:
        """Why every grasp checked is out of the arm's reach: how many for each reason, and
        how far the nearest is from the arm's base."""
        from robot_io.reach import REFUSAL_KINDS

        base = np.asarray(self.source.T_world_base, dtype=np.float64)[:3, 3]
        near = min(float(np.linalg.norm(g.p_world - base)) for g in grasps)
        said = ", ".join(f"{c} {REFUSAL_KINDS.get(k, k)}" for k, c in kinds.items())
        return (
            f"all {len(grasps)} grasps checked are out of the arm's reach (the nearest is "
            f"{near:.2f} m from the arm's base): {said}; move the object nearer the arm or "
            f"choose another part; the first: {first}"
        )

    def _do_plan_grasp(self, index: int = 0) -> PreparedPlan:
        return self._prepare("plan_grasp", self._plan_grasp_at(self._start_now(), index), index)

    def _plan_grasp_at(self, start: PlanStart, index: int) -> Plan:
        _refuse_for_hand("plan_grasp", start.held)
        g = self.grasps
        if g is None or not g.grasps:
            raise VerbRefusedError("plan_grasp: no grasps proposed; propose grasps first")
        if not 0 <= index < len(g.grasps):
            raise ValueError(f"plan_grasp: grasp {index} does not exist (0..{len(g.grasps) - 1})")
        robot = self.source.robot
        if robot is not None:
            # Refuse out-of-reach plans now, before the operator is asked to approve them.
            plan, _ = self._reachable_plan(index, g, robot, start)
        else:
            plan = self._make_plan(index, g)
        return plan

    def _prepare(self, verb: str, plan: Plan, index: int = -1) -> PreparedPlan:
        """Make ``plan`` the one shown and the only one ``execute`` runs."""
        preview, note = self._preview(plan)
        prepared = PreparedPlan(
            plan, plan.content_hash(), index, self.scene_version, plan.describe(), preview, note
        )
        with self._lock:
            self.prepared = prepared
            self._stale_plan = None
        self._emit("plan", verb, f"plan {prepared.plan_hash[:12]}", prepared=prepared)
        return prepared

    def _preview(self, plan: Plan) -> tuple[Any, str]:
        """``plan`` posed step by step from the arm's joints now (app.motion_preview), with
        its clearance to the scene's Gaussians; or None and why not."""
        from app.motion_preview import motion_preview

        robot = self.source.robot
        if robot is None:
            return None, "no robot: nothing to preview"
        t0 = time.perf_counter()
        try:
            st = robot.state()
            preview = motion_preview(
                plan,
                st.q,
                self._executor_for(robot).reach,
                self._obstacles(plan),
                self.config.preview,
                T_base_ee_start=st.T_base_ee,
                width_start_m=st.gripper_width_m,
            )
        except ValueError as e:  # a plan the arm cannot follow: the message says where
            return None, f"no preview: {e}"
        return replace(preview, seconds=time.perf_counter() - t0), ""

    def _obstacles(self, plan: Plan) -> Any:
        """What the hand of ``plan`` must keep clear of: the scene's Gaussians but those it
        grasps, holds or slides, named by the scene's object list; and the table top."""
        from app.motion_preview import NO_OBSTACLES, scene_obstacles

        scene, t = self.scene, self.table
        table = None if t is None else (t.height_m, t.center_xy_m, t.size_xy_m)
        if scene is None:
            return (
                NO_OBSTACLES
                if table is None
                else scene_obstacles(np.zeros((0, 3)), [], table=table)
            )
        masks = [self._grasped_mask(plan), self._slide_masks.get(plan.content_hash())]
        if self.held is not None:
            masks.append(self.held.mask)
        with self.scene_lock:
            # Copies: the tracker moves the Gaussians in place once the lock is let go.
            means = np.array(scene.means.detach().cpu(), dtype=np.float64)
            opacities = np.array(scene.opacities.detach().cpu(), dtype=np.float64)
            objects = [(o.id, o.indices) for o in scene.objects]
        exclude = np.zeros(len(means), dtype=bool)
        for m in masks:
            m = None if m is None else np.asarray(m.cpu() if hasattr(m, "cpu") else m, bool)
            if m is not None and m.shape == exclude.shape:
                exclude |= m
        return scene_obstacles(means, opacities, objects, exclude, table, self.config.preview)

    def _do_adopt_plan(self, plan: Plan) -> PreparedPlan:
        """Make an already-shown plan (e.g. one a CLI dry run saved) the prepared plan,
        after the same reach check; executing it still needs its hash."""
        robot = self.source.robot
        if robot is not None:
            st = robot.state()
            self._executor_for(robot).reach.check_plan(plan, st.q, st.T_base_ee)
        return self._prepare("adopt_plan", plan)

    def _object_name(self, text: str, mask: Any = None) -> str:
        """The simulator's name of the object the operator asked for (ground truth only
        judges): the words when they are its name ("mug"), else the name most of the
        selected Gaussians ``mask`` [N] carry in the scene's ground-truth labels (the
        operator's "cup"); "" without either."""
        names = self.source.object_names
        if text in names or not names or mask is None or self.scene is None:
            return text if text in names else ""
        from splat.ground_truth import scene_ground_truth

        gt = scene_ground_truth(self.scene)
        sel = np.asarray(mask.cpu() if hasattr(mask, "cpu") else mask, dtype=bool)
        if gt is None or sel.shape != gt.object_ids.shape:
            return ""
        ids = gt.object_ids[sel]
        ids = ids[ids >= 0]
        if not len(ids):
            return ""
        name = gt.object_names[int(np.bincount(ids).argmax())]
        return name if name in names else ""

    def _executor_for(self, robot: Any):
        if self._executor is None:
            from robot_io.execute import Executor

            self._executor = Executor(
                robot,
                self.gate,
                config=self.config.execute,
                object_pose=self.source.object_pose if self.source.kind == "sim" else None,
                sleep=self.source.sleep,
                progress=self._progress_fn("execute"),
            )
        return self._executor

    def _do_execute(self, plan_hash: str) -> ExecutionResult:
        robot = self.source.robot
        prepared = self.prepared
        if prepared is None and self._stale_plan:
            raise VerbRefusedError(
                "execute: no plan is prepared: the plan shown went stale when the scene "
                f"changed ({self._stale_plan}); plan again"
            )
        if prepared is None:
            raise VerbRefusedError("execute: no plan is prepared; plan a grasp")
        _check_approved_plan(prepared, plan_hash)
        if prepared.scene_version != self.scene_version:
            raise VerbRefusedError(
                f"execute: the scene changed since the plan was made ({self._changed_why}); "
                "plan again"
            )
        why = _hand_refusal(_PLAN_VERB.get(prepared.plan.kind, ""), self.held, "execute")
        if why:
            raise VerbRefusedError(why)
        approval = self.gate.issue(prepared.plan)
        with self._lock:
            if approval.token in self._used_tokens:
                raise VerbRefusedError("execute: this plan was already executed; plan again")
            self._used_tokens.add(approval.token)
        chain = self.chain if self._busy == "execute_chain" else None
        self._emit(
            "approved",
            "execute",
            f"approved plan {prepared.plan_hash[:12]}",
            prepared=prepared,
            plan_hash=prepared.plan_hash,
            chain_hash=None if chain is None else chain.chain_hash,
        )
        follow = self._follower(prepared.plan)
        try:
            result = self._executor_for(robot).execute(
                prepared.plan, approval.token, on_step=follow.on_step
            )
        finally:
            follow.stop()
        with self._lock:
            self.last_execution = result
        self._after_execution(prepared, result, follow)
        # The world changed (an object was lifted, or the arm stopped somewhere).
        self._scene_changed(f"executed {prepared.plan.kind} plan")
        following = self._chain_step_done(prepared, result)  # at the version this step left
        self._emit(
            "executed",
            "execute",
            "succeeded" if result.ok else (result.reason or "failed"),
            result=result,
            plan_hash=prepared.plan_hash,
        )
        if following is not None:  # a step approved alone: the chain's next one is shown
            self._prepare("plan_chain", following.plan)
        return result

    # ------------------------------------------------------------------ the hand and tasks
    def _start_now(self) -> PlanStart:
        robot = self.source.robot
        if robot is None:
            return PlanStart(None, None, self.held, self._drawer)
        st = robot.state()
        return PlanStart(st.q, st.T_base_ee, self.held, self._drawer)

    def _reach_end(self, verb: str, plan: Plan, start: PlanStart) -> np.ndarray | None:
        """Refuse ``plan`` unless the arm can follow it from ``start``; its last joints."""
        from robot_io.reach import PlanRefusedError

        robot = self.source.robot
        if robot is None or start.q is None:
            return None
        try:
            report = self._executor_for(robot).reach.check_plan(plan, start.q, start.T_base_ee)
        except PlanRefusedError as e:
            raise VerbRefusedError(f"{verb}: {e}") from None
        return report.q_path[-1]

    def _after(self, plan: Plan, start: PlanStart, q_end: np.ndarray | None) -> PlanStart:
        """Where the next plan of a chain starts, if ``plan`` runs as planned."""
        from robot_io.plans import Move, MoveJoints

        T = start.T_base_ee
        for step in plan.steps:
            if isinstance(step, Move):
                T = step.T_base_ee
            elif isinstance(step, MoveJoints) and q_end is not None:
                T = self._executor_for(self.source.robot).reach.fk(q_end)
        held = self._held_after(plan, start.held, plan.steps)
        drawer = _drawer_after(plan, start.drawer)
        return PlanStart(start.q if q_end is None else q_end, T, held, drawer)

    def _held_after(self, plan: Plan, held: Held | None, steps: Sequence[Any]) -> Held | None:
        """What the hand holds after ``steps`` of ``plan`` ran: a close takes the plan's
        object, an open lets go."""
        from robot_io.plans import Close, Open

        for step in steps:
            if isinstance(step, Open):
                held = None
            elif isinstance(step, Close):
                held = self._held_by(plan)
        return held

    def _held_by(self, plan: Plan) -> Held:
        """What a grasp (or drawer) plan's close takes into the hand."""
        approach = next(m for m in plan.moves if m.label == "approach")
        T_world_grasp = plan.T_world_base @ approach.T_base_ee
        if plan.kind == "drawer":
            return Held("the drawer handle", time.time(), plan.content_hash(), T_world_grasp)
        asked = (plan.meta.get("query") or {}).get("object")
        name = asked or plan.target or "the object"
        mask = self._grasped_mask(plan)
        back = np.eye(4) if mask is None else self._tracked_back(mask)
        return Held(name, time.time(), plan.content_hash(), T_world_grasp, mask, back)

    def _grasped_mask(self, plan: Plan) -> Any:
        """The Gaussians [N] bool a grasp plan closes on: the selection it was planned on,
        while it is the engine's (None when not known, e.g. a plan from a file)."""
        asked = (plan.meta.get("query") or {}).get("object")
        qr, scene = self.query_result, self.scene
        if qr is None or scene is None or qr.object.empty or asked != qr.object_text:
            return None
        return qr.object.mask(len(scene))

    def _follower(self, plan: Plan) -> Any:
        """What rides with the hand while ``plan`` runs (app.follow.PlanFollower)."""
        from app.follow import PlanFollower

        held = self.held
        rider = None
        if held is not None and held.mask is not None:
            rider = self._rider(held.mask, held.name)

        def at_close():
            if plan.kind == "grasp":
                return self._rider(self._grasped_mask(plan), plan.target or "the object")
            if plan.kind == "drawer" and plan.meta.get("distance_m", 0) > 0:
                n = np.asarray(plan.meta["n_world"], dtype=np.float64)
                return self._rider(self._slide_masks.get(plan.content_hash()), "drawer", n)
            return None

        return PlanFollower(at_close, rider, None if held is None else held.T_moved)

    def _rider(self, mask: Any, name: str, axis: np.ndarray | None = None) -> Any:
        """A started app.follow.HandRider moving ``mask`` with the hand (None: nothing to move)."""
        from app.follow import HandRider

        robot, scene = self.source.robot, self.scene
        if robot is None or mask is None or scene is None or len(scene) != len(mask):
            return None
        T_world_base = self.source.T_world_base
        self._ride_T = np.eye(4)  # the ride's motion applied so far (the views' node pose)
        self._emit("ride", None, f"{name} rides with the hand", object=name, mask=mask, T=None)

        def moved(T: np.ndarray) -> None:
            self._ride_T = T
            self._emit("ride", None, "", object=name, T=T)

        return HandRider(
            scene,
            mask,
            lambda: T_world_base @ robot.state().T_base_ee,
            axis=axis,
            rate_hz=self.config.follow.ride_rate_hz,
            lock=self.scene_lock,
            on_move=moved,
        ).start()

    def _tracked_back(self, mask: Any) -> np.ndarray:
        """The motion back to where a tracked, moved object stood before it was moved."""
        session = self._track
        if session is None or not session.moved or len(session.mask) != len(mask):
            return np.eye(4)
        a, b = session.mask.bool(), mask.bool()
        inter, union = int((a & b).sum()), int((a | b).sum())
        if union == 0 or inter / union < 0.5:
            return np.eye(4)
        return np.linalg.inv(np.asarray(session.info.T_total, dtype=np.float64))

    def _after_execution(self, prepared: PreparedPlan, result: ExecutionResult, follow) -> None:
        """The hand, the drawer and the Gaussians after ``prepared`` ran; ``follow`` (an
        app.follow.PlanFollower) moved the Gaussians that rode with the hand."""
        plan = prepared.plan
        done = plan.steps[: result.steps_done]
        held = self._held_after(plan, self.held, done)
        if result.error_kind == "drop":
            held = None
        if held is not None and follow.T_held is not None:
            held = replace(held, T_moved=follow.T_held)
        if held is not None and plan.kind == "grasp" and follow.T_closed is not None:
            # The hand as measured when it closed, not as planned: a place carries the
            # object from where the hand really holds it.
            held = replace(held, T_world_grasp=follow.T_closed)
        drawer = self._drawer
        if result.ok:
            drawer = _drawer_after(plan, drawer)
            if drawer is not None and plan.meta.get("distance_m", 0) > 0:
                drawer = {**drawer, "mask": self._slide_masks.pop(plan.content_hash(), None)}
        if result.ok and plan.meta.get("in_drawer") and follow.released is not None:
            drawer = _drawer_holds(drawer, follow.released[0])
        if result.ok and plan.kind == "drawer" and plan.meta["distance_m"] < 0:
            self._slide_shut(plan)
        with self._lock:
            self.held, self._drawer = held, drawer
            if follow.moved:  # grasps on the object point at where it was
                self.grasps = None
        if follow.moved:
            self._emit("grasps", None, "cleared", result=None)
        T_after, put_down = np.eye(4), None
        if follow.released is not None and plan.kind != "drawer":
            mask, T_moved = follow.released
            T_after = self._put_down(plan, mask, T_moved, released=self.held is None)
            put_down = (mask, T_after @ T_moved)
        if follow.rode:
            # The ride's end. The ride's motion, then the fall and the look at rest after it,
            # are all that moved the ridden Gaussians: the views keep them in their own node
            # posed by T (no resend of the scene), until their next full redraw.
            self._emit("ride", None, "", object=None, T=T_after @ self._ride_T)
        if put_down is not None:
            if self.config.follow.refine:
                self._refine_moved(*put_down, what="the object")
        elif follow.released is not None and self.config.follow.refine:
            self._refine_moved(*follow.released, what="the drawer")
        elif plan.kind == "grasp" and result.ok and held is not None and held.mask is not None:
            self._look_in_hand(held)
        self._emit("hand", "execute", _hand_text(held), hand=self.state().hand)

    def _look_in_hand(self, held: Held) -> None:
        """The lifted object, held still, looked at in the live cameras: closing the fingers
        can push it in the hand, which the hand's pose does not show. Its Gaussians move to
        where it is seen; ``T_moved`` stays the hand's motion, so that a place computed
        from them puts the object, as it sits in the hand now, where it was asked."""
        from app.follow import settle_at_rest

        if not self.config.follow.look_in_hand:
            return
        frames = self._frames_after("look in the hand")
        with self.scene_lock:
            if not frames or self.scene is None or len(self.scene) != len(held.mask):
                return
        found = settle_at_rest(
            self.scene,
            held.mask,
            frames,
            self.config.track,
            self.config.follow,
            lock=self.scene_lock,
        )
        if not found.reason:
            self._emit(
                "scene",
                "execute",
                f"{held.name} seen in the hand {found.correction_m * 100:.1f} cm from where the "
                "grasp left it",
                settled=found.as_dict(),
            )

    def _slide_shut(self, plan: Plan) -> None:
        """A push closed the drawer: its Gaussians, and those of what was put in it, slide
        in by the opening (a push to the closed stop, ``push_press_m``: all of it; else it
        ends ``push_stop_m`` out)."""
        import torch

        dr = self._drawer or {}
        mask = dr.get("mask")
        inside = dr.get("contents")
        if mask is not None and inside is not None and len(inside) == len(mask):
            mask = mask | inside.to(mask.device)
        d = -float(plan.meta["distance_m"])
        if dr.get("face_m") is None:
            d -= self.config.plan.push_stop_m
        with self.scene_lock:
            if mask is None or self.scene is None or len(self.scene) != len(mask) or d <= 0:
                return
            M = np.eye(4)
            M[:3, 3] = -np.asarray(plan.meta["n_world"], dtype=np.float64) * d
            self.scene.apply_rigid(torch.as_tensor(M, dtype=torch.float32), mask)
        self._emit("scene", "execute", f"slid the drawer's Gaussians in by {d * 100:.1f} cm")
        if self.config.follow.refine:
            self._refine_moved(mask, M, what="the drawer")

    def _put_down(
        self, plan: Plan, mask: Any, T_moved: np.ndarray, *, released: bool
    ) -> np.ndarray:  # [4, 4] world -> world
        """An object was let go where the hand put it (``T_moved`` since the grasp): it falls
        to where ``plan`` meant it to rest (the place's clearance) and a look at rest
        corrects its pose; the motion both applied to its Gaussians."""
        import torch

        from app.follow import fall_to_rest, settle_at_rest

        cfg = self.config.follow
        with self.scene_lock:
            if self.scene is None or len(self.scene) != len(mask):
                return np.eye(4)
            m = mask.to(self.scene.device)
            now = self.scene.means.detach()[m].double().mean(0).cpu().numpy()
            planned = plan.meta.get("T_world_object_motion")
            F = fall_to_rest(now, T_moved, None if planned is None else np.asarray(planned))
            self.scene.apply_rigid(torch.as_tensor(F, dtype=torch.float32), m)
        T_after = F
        settled = None
        frames = self._frames_after("the look at rest") if released and cfg.settle else None
        if frames:
            settled = settle_at_rest(
                self.scene, mask, frames, self.config.track, cfg, lock=self.scene_lock
            )
        if settled is not None:
            T_after = settled.T_correction @ T_after
            c = settled.centre_m
            why = "" if not settled.reason else f" (pose as put down: {settled.reason})"
            msg = f"put down at x {c[0]:.3f}, y {c[1]:.3f}, z {c[2]:.3f} m{why}"
            # Only the put-down object moved: the ride's end that follows poses it.
            self._emit("scene", "execute", msg, settled=settled.as_dict())
        return T_after

    def _frames_after(self, what: str) -> list[Frame]:
        """Live frames for ``what`` follows a motion; none (and the operator told why) from a
        source without live cameras or a camera that brought none: the motion is done."""
        try:
            return self.source.live_frames()
        except (NoFrameError, RuntimeError) as e:
            # Nothing moved: a log line, not a scene event (that redraws every page).
            self._emit("log", "execute", f"no {what}: {e}", skipped=what)
            return []

    def _refine_moved(self, mask: Any, T_moved: np.ndarray, what: str) -> None:
        """The regions ``mask`` left and came to by the motion ``T_moved`` are to be
        re-optimised: now (``follow.refine``), or by the next ``refine``."""
        with self._lock:
            self._moved_region = (mask, np.asarray(T_moved), what)
        if self.config.follow.refine:
            self._refine_region()

    def _refine_region(self) -> dict | None:
        """Re-optimise the region of the last robot move (``_refine_moved``); its report."""
        from track.refine import refine_after_move

        mask, T_moved, what = self._moved_region
        frames = self._frames_after("re-optimisation")
        with self.scene_lock:
            if not frames or self.scene is None or len(self.scene) != len(mask):
                return None
            n = len(self.scene)
            report = refine_after_move(
                self.scene, mask, T_moved, frames, self.config.track, self.config.splat
            )
            added = len(self.scene) - n
        with self._lock:
            self._moved_region = None
        if added:  # the new Gaussians are appended: masks of the old ones grow
            self._reset_selection()
            dr = self._drawer
            for key in ("mask", "contents"):
                if dr is not None and dr.get(key) is not None:
                    dr[key] = _grown(dr[key], added)
            self._slide_masks = {k: _grown(m, added) for k, m in self._slide_masks.items()}
        msg = f"re-optimised the region {what} left and came to (+{report.added} Gaussians)"
        self._emit("scene", "refine", msg, refine=report.seconds)
        return {"added": report.added, "optimised": report.optimised, "seconds": report.seconds}

    def _held_points(self, verb: str, held: Held) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The held object's Gaussian centres [K, 3] and every other one's centres [M, 3]
        and opacities [M]."""
        if held.mask is None:
            raise VerbRefusedError(
                f"{verb}: the Gaussians of {held.name} are not known (its grasp came from a "
                "plan file): release it, or put it back"
            )
        with self.scene_lock:
            if self.scene is None or len(self.scene) != len(held.mask):
                raise VerbRefusedError(
                    f"{verb}: the scene was rebuilt or loaded since {held.name} was grasped: "
                    "release it, or put it back"
                )
            means = self.scene.means.detach().cpu().numpy().astype(np.float64)
            opacity = self.scene.opacities.detach().cpu().numpy()
        m = held.mask.cpu().numpy().astype(bool)
        back = np.linalg.inv(held.T_moved)  # where they stood when the hand closed
        return means[m] @ back[:3, :3].T + back[:3, 3], means[~m], opacity[~m]

    def _carry(
        self,
        verb: str,
        start: PlanStart,
        held: Held,
        M: np.ndarray,
        kind: str,
        meta: dict,
        support: tuple[str, float, np.ndarray] | None = None,
    ) -> Plan:
        """Spot check and plan: carry ``held`` so that the object moves by ``M`` [4, 4];
        ``support``: (name, surface height [m], its Gaussians [N] bool) when it is put on
        something other than the table."""
        from app.place import check_spot
        from robot_io.plans import carry_plan

        if held.mask is not None or kind == "place":
            pts, others, opacity = self._held_points(verb, held)
            if support is not None:  # the receptacle's own Gaussians do not occupy its top
                keep = ~support[2][~held.mask.cpu().numpy().astype(bool)]
                others, opacity = others[keep], opacity[keep]
            moved = pts @ M[:3, :3].T + M[:3, 3]
            why = check_spot(
                moved,
                others,
                opacity,
                self.table,
                self.config.place,
                name=held.name,
                grasped_points=pts,
                support_z_m=None if support is None else support[1],
                support="" if support is None else support[0],
            )
            if why:
                raise VerbRefusedError(f"{verb}: {why}")
        plan = carry_plan(
            M @ held.T_world_grasp,
            self.source.T_world_base,
            self.config.plan,
            kind=kind,
            target=self._object_name(held.name, held.mask),
            meta={**meta, "holding": held.name, "T_world_object_motion": np.round(M, 6).tolist()},
        )
        self._reach_end(verb, plan, start)
        return plan

    def _plan_place_at(
        self, start: PlanStart, x_m: float, y_m: float, yaw_deg: float | None = None
    ) -> Plan:
        from app.place import place_motion

        verb = "plan_place"
        held = _refuse_for_hand(verb, start.held)
        x, y = _finite(verb, "x_m", x_m), _finite(verb, "y_m", y_m)
        yaw = None if yaw_deg is None else _finite(verb, "yaw_deg", yaw_deg)
        pts, _, _ = self._held_points(verb, held)
        M = place_motion(pts, x, y, yaw)
        return self._carry(verb, start, held, M, "place", {"place_at": [x, y, yaw]})

    def _plan_place_on_at(self, start: PlanStart, text: str, yaw_deg: float | None = None) -> Plan:
        from app.place import place_motion, spot_on

        verb = "plan_place_on"
        held = _refuse_for_hand(verb, start.held)
        text = (text or "").strip() if isinstance(text, str) else ""
        if not text:
            raise ValueError(f"{verb}: the receptacle text is empty; type what to put it on (pan)")
        yaw = None if yaw_deg is None else _finite(verb, "yaw_deg", yaw_deg)
        pts, _, _ = self._held_points(verb, held)
        with self.scene_lock:  # the operator's selection (query_result) stays as it is
            sel = self._query_obj().object(text)
            if sel.empty:
                raise VerbRefusedError(f"{verb}: nothing selected for {text!r}: {sel.reason}")
            on = sel.mask(len(self.scene)).cpu().numpy().astype(bool)
            means = self.scene.means.detach().cpu().numpy().astype(np.float64)
            opacity = self.scene.opacities.detach().cpu().numpy()
        mine = held.mask.cpu().numpy().astype(bool)
        on &= ~mine
        if self._opened_in(start.drawer, on):
            return self._plan_place_in_drawer(verb, start, held, text, sel, on, pts, yaw)
        rest = ~on & ~mine
        spot = spot_on(
            means[on], pts, means[rest], opacity[rest], yaw, self.config.place,
            name=held.name, receptacle=text,
        )  # fmt: skip
        if isinstance(spot, str):
            raise VerbRefusedError(f"{verb}: {spot}")
        x, y, z = spot
        M = place_motion(pts, x, y, yaw, z_m=z)
        meta = {"place_on": text, "receptacle": self._object_name(text, on) or text}
        meta["place_at"] = [round(x, 6), round(y, 6), yaw, round(z, 6)]
        return self._carry(verb, start, held, M, "place", meta, support=(text, z, on))

    def _opened_in(self, drawer: dict | None, on: np.ndarray) -> bool:
        """Whether the receptacle ``on`` [N] bool holds the drawer this engine opened (by
        the start of the plan): its sliding Gaussians, or those planned to slide."""
        if drawer is None:
            return False
        mask = drawer.get("mask")
        if mask is None:
            mask = self._slide_masks.get(drawer.get("plan"))
        if mask is None or len(mask) != len(on):
            return False
        return bool((mask.cpu().numpy().astype(bool) & on).any())

    def _plan_place_in_drawer(
        self, verb: str, start: PlanStart, held: Held, text: str, sel: Selection, on, pts, yaw
    ) -> Plan:
        """Into the drawer opened (``start.drawer``): the spot from its front's Gaussians
        (``app.drawer_spot``), the hand turned so that its housing (20 cm along the
        closing axis) lies across the drawer, not along its pull."""
        from app.drawer_spot import floor_z, spot_in_drawer
        from app.place import place_motion
        from grasp.gripper import gripper_boxes

        dr = start.drawer
        n = np.asarray(dr["n_world"], dtype=np.float64)
        with self.scene_lock:
            front = self._query_obj().part(self.config.follow.front_part, sel)
            means = self.scene.means.detach().cpu().numpy().astype(np.float64)
        if front.empty:
            raise VerbRefusedError(
                f"{verb}: the {text}'s {self.config.follow.front_part} was not found: "
                f"{front.reason}; its inside is placed from it"
            )
        fp = means[front.indices.cpu().numpy()]
        if dr.get("mask") is None:  # planned ahead of the pull: where it will leave them
            fp = fp + n * dr["opening_m"]
        # The hand's housing, as a grid of points (hand frame); only what of it comes below
        # the front's top edge must fit inside (above, it clears the front and the carcass).
        c, h = gripper_boxes(self.config.grasp.gripper)[0]
        g = np.linspace(-1.0, 1.0, 5)
        palm = c + np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) * h
        top = float(np.percentile(fp[:, 2], 98)) + self.config.drawer_spot.clearance_m
        y = held.T_world_grasp[:3, 1]
        across = np.degrees(np.arctan2(n[0], -n[1]))  # the level direction square to n
        floor = floor_z(fp, self.config.drawer_spot)
        turns = [yaw] if yaw is not None else []
        if yaw is None:  # the closing axis across the drawer, either way round
            base = across - np.degrees(np.arctan2(y[1], y[0]))
            turns = [(base + k * 180.0 + 180.0) % 360.0 - 180.0 for k in (0, 1)]
        refusals = []
        for turn in turns:
            M0 = place_motion(pts, 0.0, 0.0, turn)  # about the object's centre
            T_hand = M0 @ held.T_world_grasp
            moved = pts @ M0[:3, :3].T + M0[:3, 3]
            hand = palm @ T_hand[:3, :3].T + T_hand[:3, 3]
            # Heights as the hand will stand over the floor (the object's bottom on it).
            rise = floor + self.config.plan.place_clearance_m - float(np.percentile(moved[:, 2], 2))
            hand = hand[hand[:, 2] + rise < top]
            spot = spot_in_drawer(
                fp, n, dr["opening_m"], np.vstack([moved[:, :2], hand[:, :2]]),
                self.config.drawer_spot,
            )  # fmt: skip
            if isinstance(spot, str):
                refusals.append(spot)
                continue
            x, y_m, z = spot
            M = place_motion(pts, x, y_m, turn, z_m=z)
            meta = {"place_on": text, "receptacle": "the opened drawer", "in_drawer": True}
            meta["place_at"] = [round(x, 6), round(y_m, 6), round(turn, 3), round(z, 6)]
            try:
                return self._carry(verb, start, held, M, "place", meta, support=(text, z, on))
            except VerbRefusedError as e:
                refusals.append(str(e).removeprefix(f"{verb}: "))
        raise VerbRefusedError(f"{verb}: into the opened drawer: {'; '.join(refusals)}")

    def _plan_put_back_at(self, start: PlanStart) -> Plan:
        held = _refuse_for_hand("plan_put_back", start.held)
        return self._carry("plan_put_back", start, held, held.T_world_back, "reset", {})

    def _hand_pose(self, verb: str, start: PlanStart) -> np.ndarray:
        if start.T_base_ee is None:
            raise VerbRefusedError(f"{verb}: {self.source.description} has no robot")
        return self.source.T_world_base @ start.T_base_ee

    def _plan_release_at(self, start: PlanStart) -> Plan:
        from robot_io.plans import release_plan

        held = _refuse_for_hand("plan_release", start.held)
        plan = release_plan(
            self._hand_pose("plan_release", start),
            self.source.T_world_base,
            self.config.plan,
            target=self._object_name(held.name, held.mask),
        )
        self._reach_end("plan_release", plan, start)
        return plan

    def _plan_home_at(self, start: PlanStart) -> Plan:
        from robot_io.franky_robot import RobotConfig
        from robot_io.plans import home_plan

        T_world_ee = self._hand_pose("plan_home", start)
        rcfg = getattr(self.source.robot, "config", None)
        q_home = getattr(rcfg, "home_q_rad", RobotConfig().home_q_rad)
        plan = home_plan(T_world_ee, np.asarray(q_home), self.source.T_world_base, self.config.plan)
        self._reach_end("plan_home", plan, start)
        return plan

    def _plan_open_drawer_at(
        self,
        start: PlanStart,
        distance_m: float = 0.12,
        object: str = "drawer",
        part: str = "handle",
    ) -> Plan:
        verb = "plan_open_drawer"
        _refuse_for_hand(verb, start.held)
        d = _finite(verb, "distance_m", distance_m)
        if not 0 < d <= self.config.max_drawer_m:
            raise ValueError(
                f"{verb}: distance_m={d:g} must be in (0, {self.config.max_drawer_m:g}] m"
            )
        qr = self._do_query(object, part)
        if qr.reason:
            raise VerbRefusedError(f"{verb}: the {object}'s {part} was not found: {qr.reason}")
        with self.scene_lock:
            means = self.scene.means.detach().cpu().numpy().astype(np.float64)
            opacity = self.scene.opacities.detach().cpu().numpy().astype(np.float64)
        bar = means[qr.part.indices.cpu().numpy()]
        n = self._drawer_normal(verb, qr, means, bar)
        front, why = self._handle_grasps(qr, means, opacity, bar, n)
        if not front:
            raise VerbRefusedError(
                f"{verb}: no grasp on the handle approaches it from in front, closing across "
                f"its bar (within {self.config.drawer_approach_deg:g}° of "
                f"{np.round(-n, 2).tolist()}): {why}"
            )
        plan = self._drawer_grasp(verb, start, front, n, d)
        self._slide_masks[plan.content_hash()] = self._sliding(qr)
        return plan

    def _drawer_normal(self, verb: str, qr: QueryResult, means, bar) -> np.ndarray:
        """The way the drawer opens [3] (unit, level): its front panel's normal (the part
        query's ``follow.front_part``), else square to the handle's bar, signed from the
        drawer's centre to its handle. The handle-minus-centre direction alone was 14° off
        the slide on seed 0 (the cabinet's Gaussians are not centred on the drawer)."""
        from grasp.bar import bar_axis, front_normal

        body = means[qr.object.indices.cpu().numpy()].mean(axis=0)
        out = bar.mean(axis=0) - body
        out[2] = 0.0
        if np.linalg.norm(out) < 0.01:
            raise VerbRefusedError(
                f"{verb}: the handle's centre lies {np.linalg.norm(out) * 100:.1f} cm from the "
                "drawer's (in x/y): cannot tell which way the drawer opens"
            )
        with self.scene_lock:
            panel = self._query_obj().part(self.config.follow.front_part, qr.object)
        n = None if panel.empty else front_normal(means[panel.indices.cpu().numpy()], out)
        if n is None and len(bar) >= 3:  # square to the bar, level
            n = np.cross(bar_axis(bar), [0.0, 0.0, 1.0])
            n = n if n @ out >= 0 else -n
        n = out if n is None or np.linalg.norm(n) < 0.5 else n
        return n / np.linalg.norm(n)

    def _handle_grasps(self, qr: QueryResult, means, opacity, bar, n) -> tuple[list, str]:
        """Hands on the handle that approach the front along -n and close across its bar,
        as (grasp, how far the bar's outer face lies beyond the hand along n [m], None when
        not known): built on the bar (``grasp.bar``) first, then the sampler's that
        qualify; and why there are none."""
        from grasp.bar import bar_axis, bar_grasps, bar_section

        out, why = [], []
        sec = bar_section(bar, n)
        if isinstance(sec, str):
            why.append(f"bar: {sec}")
        else:
            others = np.ones(len(means), dtype=bool)
            others[qr.part.indices.cpu().numpy()] = False
            res = bar_grasps(sec, n, means[others], opacity[others], self.config.grasp.gripper)
            out = [(g, sec.face_m) for g in res.grasps]
            if res.reason:
                why.append(f"bar: {res.reason}")
        # Grasped from in front: fingers above and below the bar, approaching into the front.
        config = replace(self.config.grasp, max_approach_angle_deg=None)
        grasps = self._grasps_on(qr.part, qr.object, config)
        cos_max = np.cos(np.deg2rad(self.config.drawer_approach_deg))
        # The fingers close across the bar, not along it: the closing axis (grasp y) within
        # the same angle of square to the handle's long axis (its Gaussians' main direction).
        axis = bar_axis(bar)
        sin_max = np.sin(np.deg2rad(self.config.drawer_approach_deg))
        sampled = [
            g
            for g in grasps.grasps
            if g.T_world_grasp[:3, 2] @ -n >= cos_max
            and abs(g.T_world_grasp[:3, 1] @ axis) <= sin_max
        ]
        if not sampled:
            why.append(f"sampler: none qualify of {len(grasps.grasps)} proposed")
            why += [grasps.reason] if grasps.reason else []
        # A sampled hand's depth on the bar is not known: the push after it stops where
        # PlanConfig.push_stop_m says, not at the bar's face.
        return out + [(g, None) for g in sampled], "; ".join(why)

    def _sliding(self, qr: QueryResult) -> Any:
        """The drawer's Gaussians [N] bool that slide with its handle: the handle and the
        drawer's front (``follow.front_part``, by the part query)."""
        with self.scene_lock:
            q = self._query_obj()
            front = q.part(self.config.follow.front_part, qr.object)
            mask = qr.part.mask(len(self.scene))
            if not front.empty:
                mask = mask | front.mask(len(self.scene))
        return mask

    def _drawer_grasp(self, verb, start, grasps, n, d) -> Plan:
        """The first of ``grasps`` ((grasp, face_m) pairs, or its twin) whose pull of ``d``
        along ``n`` the arm can follow; the plan's meta keeps the bar's face for the push."""
        from robot_io.plans import drawer_plan
        from robot_io.reach import PlanRefusedError, reachable_plan

        def make(T, w, face_m):
            meta = {} if face_m is None else {"face_m": round(float(face_m), 6)}
            return drawer_plan(
                T, w, n, d, self.source.T_world_base, self.config.plan, target="drawer", meta=meta
            )

        robot = self.source.robot
        first = None
        for g, face_m in grasps[: self.config.reach_check_top]:
            w = min(g.width_m, self.config.plan.open_width_m)
            if robot is None or start.q is None:
                return make(g.T_world_grasp, w, face_m)
            try:
                plan, _ = reachable_plan(
                    self._executor_for(robot).reach,
                    lambda T, w=w, f=face_m: make(T, w, f),
                    g.T_world_grasp,
                    start.q,
                    start.T_base_ee,
                )
                return plan
            except PlanRefusedError as e:
                first = first or str(e)
        raise VerbRefusedError(f"{verb}: no handle grasp is reachable; the first: {first}")

    def _plan_close_drawer_at(self, start: PlanStart) -> Plan:
        from robot_io.plans import push_plan

        verb = "plan_close_drawer"
        _refuse_for_hand(verb, start.held)
        dr = start.drawer
        if dr is None:
            raise VerbRefusedError(
                f"{verb}: no drawer was opened in this session; the handle's pose after a pull "
                "is known only for a drawer this engine opened"
            )
        stop_m = None  # the hand's depth on the bar unknown: PlanConfig.push_stop_m
        if dr.get("face_m") is not None:
            # To the closed stop: the shut fingertips (tcp_to_tip past the hand) pressed
            # push_press_m past where they meet the closed bar's outer face.
            tip = self.config.grasp.gripper.tcp_to_tip_m
            stop_m = dr["face_m"] + tip - self.config.plan.push_press_m
        plan = push_plan(
            dr["T_world_grasp"],
            dr["n_world"],
            dr["opening_m"],
            self.source.T_world_base,
            self.config.plan,
            target="drawer",
            stop_m=stop_m,
        )
        self._reach_end(verb, plan, start)
        return plan

    def _do_plan_place(self, x_m: float, y_m: float, yaw_deg: float | None = None):
        return self._prepare(
            "plan_place", self._plan_place_at(self._start_now(), x_m, y_m, yaw_deg)
        )

    def _do_plan_place_on(self, text: str, yaw_deg: float | None = None) -> PreparedPlan:
        plan = self._plan_place_on_at(self._start_now(), text, yaw_deg)
        return self._prepare("plan_place_on", plan)

    def _do_plan_put_back(self) -> PreparedPlan:
        return self._prepare("plan_put_back", self._plan_put_back_at(self._start_now()))

    def _do_plan_release(self) -> PreparedPlan:
        return self._prepare("plan_release", self._plan_release_at(self._start_now()))

    def _do_plan_home(self) -> PreparedPlan:
        return self._prepare("plan_home", self._plan_home_at(self._start_now()))

    def _do_plan_open_drawer(
        self, distance_m: float = 0.12, object: str = "drawer", part: str = "handle"
    ) -> PreparedPlan:
        plan = self._plan_open_drawer_at(self._start_now(), distance_m, object, part)
        return self._prepare("plan_open_drawer", plan)

    def _do_plan_close_drawer(self) -> PreparedPlan:
        return self._prepare("plan_close_drawer", self._plan_close_drawer_at(self._start_now()))

    # ------------------------------------------------------------------ chains
    def _do_plan_chain(self, steps: Sequence[tuple[str, dict]]) -> list[PreparedPlan]:
        if not steps:
            raise ValueError("plan_chain: no steps")
        start, out = self._start_now(), []
        # A drawer step queries the handle; the chain's grasp and place steps are the
        # operator's selection's, so it is put back after each step.
        qr, grasps = self.query_result, self.grasps
        try:
            for i, (verb, kwargs) in enumerate(steps):
                name = _PLANNERS.get(verb)
                if name is None:
                    raise ValueError(
                        f"plan_chain: step {i + 1} {verb!r} is not one of {sorted(_PLANNERS)}"
                    )
                try:
                    plan = getattr(self, name)(start, **kwargs)
                    q_end = self._reach_end(verb, plan, start)
                except (VerbRefusedError, ValueError) as e:
                    raise VerbRefusedError(f"plan_chain: step {i + 1} ({verb}): {e}") from None
                finally:
                    self._keep_selection(qr, grasps)
                out.append(
                    PreparedPlan(plan, plan.content_hash(), -1, self.scene_version, plan.describe())
                )
                start = self._after(plan, start, q_end)
        except Exception:
            with self._lock:
                self.chain = None
            self._emit("chain", "plan_chain", "chain dropped", chain=None)
            raise
        chain = PreparedChain(
            tuple(out),
            tuple(v for v, _ in steps),
            chain_hash([p.plan_hash for p in out]),
            self.scene_version,
            query=qr,
        )
        with self._lock:
            self.chain = chain
        self._prepare("plan_chain", out[0].plan)
        self._emit("chain", "plan_chain", f"chain {chain.chain_hash[:12]} planned", chain=chain)
        return out

    def _keep_selection(self, qr: QueryResult | None, grasps: GraspResult | None) -> None:
        """Put the operator's selection and grasps back if a chain step replaced them."""
        if self.query_result is qr and self.grasps is grasps:
            return
        with self._lock:
            self.query_result, self.grasps = qr, grasps
        self._emit("selection", "plan_chain", "selection kept", result=qr)
        self._emit("grasps", "plan_chain", "grasps kept", result=grasps)

    def chain_refusal(self, chain_hash: Any = None, from_step: Any = None) -> str | None:
        """Why the planned chain cannot run now (named by ``chain_hash`` from ``from_step``,
        when given), or None."""
        ch = self.chain
        if ch is None:
            return "execute_chain: no chain is planned; queue steps and plan the chain"
        name = ch.chain_hash[:12]
        if chain_hash is not None and (
            not isinstance(chain_hash, str) or chain_hash.strip() != ch.chain_hash
        ):
            named = chain_hash[:12] if isinstance(chain_hash, str) and chain_hash else "(none)"
            return (
                f"execute_chain: the chain changed since you looked: you approved chain {named}, "
                f"the chain now is {name}; look at the chain on screen and approve again"
            )
        if ch.failed is not None:
            return f"execute_chain: chain {name} stopped at step {ch.failed['step']}; plan again"
        if ch.finished:
            return f"execute_chain: chain {name} has run to its end; plan a new one"
        if from_step is not None and from_step != ch.done:
            return (
                f"execute_chain: you approved chain {name} from step {_step_no(from_step)}, its "
                f"next step now is {ch.done + 1}; look at the chain on screen and approve again"
            )
        if ch.scene_version != self.scene_version:
            return (
                f"execute_chain: the scene changed since chain {name} was planned "
                f"({self._changed_why}); plan again"
            )
        if self.query_result is not ch.query:
            return (
                f"execute_chain: the selection changed since chain {name} was planned; plan again"
            )
        return None

    def _check_chain(self, chain_hash: Any, from_step: Any) -> PreparedChain:
        why = self.chain_refusal("" if chain_hash is None else chain_hash, from_step)
        if why:
            raise VerbRefusedError(why)
        return self.chain

    def _do_execute_chain(self, chain_hash: str, from_step: int | None = None) -> ChainResult:
        """Each remaining step through :meth:`_do_execute` (the gate, the hand, the scene),
        prepared at the scene version its step before left; the first failure stops it."""
        from robot_io.approval import ApprovalError
        from robot_io.reach import PlanRefusedError

        chain = self._check_chain(chain_hash, from_step)
        first, results, why = chain.done, [], None
        for k in range(first, len(chain.steps)):
            why = self.chain_refusal(chain_hash, k)
            if why is None and self._cancel.is_set():
                why = "cancelled"
            if why is not None:  # the world changed under the chain, or the operator stopped
                why = why.removeprefix("execute_chain: ")
                self._chain_failed(k, chain.steps[k], f"refused before any motion: {why}")
                break
            step = chain.steps[k]
            with self._lock:
                self.prepared = replace(step, scene_version=self.scene_version)
            try:
                result = self._do_execute(step.plan_hash)
            except Exception as e:
                refused = isinstance(e, (VerbRefusedError, ApprovalError, PlanRefusedError))
                why = f"refused before any motion: {e}" if refused else f"{type(e).__name__}: {e}"
                with self._lock:  # the chain stopped here: its step is not offered alone
                    if self.prepared is not None and self.prepared.plan_hash == step.plan_hash:
                        self.prepared = None
                self._chain_failed(k, step, why)
                if not refused:
                    raise
                break
            results.append(result)
            if not result.ok:
                break
        ch = self.chain
        failed = None if ch is None or ch.failed is None else ch.failed
        return ChainResult(
            ok=failed is None and ch is not None and ch.done == len(ch.steps),
            chain_hash=chain.chain_hash,
            first_step=first + 1,
            results=tuple(results),
            failed_step=None if failed is None else failed["step"],
            reason=None
            if failed is None
            else f"step {failed['step']} ({failed['kind']}): {failed['reason']}",
        )

    def _chain_failed(self, k: int, step: PreparedPlan, reason: str) -> None:
        with self._lock:
            ch = self.chain
            if ch is None or ch.failed is not None:
                return
            ch = replace(ch, failed={"step": k + 1, "kind": step.plan.kind, "reason": reason})
            self.chain = ch
        self._emit("chain", self._busy, f"chain stopped at step {k + 1}: {reason}", chain=ch)

    def _chain_step_done(
        self, prepared: PreparedPlan, result: ExecutionResult
    ) -> PreparedPlan | None:
        """Right after an execution changed the scene: when it was the chain's next step
        (approved alone or with the chain), the chain moves on to the scene version it left,
        or stops at it. Returns the chain's next step when the step was approved alone (to
        be prepared), else None."""
        with self._lock:
            ch = self.chain
            nxt = None if ch is None else ch.next_step
            if nxt is None or nxt.plan_hash != prepared.plan_hash:
                return None
            if ch.scene_version != prepared.scene_version:
                return None  # the chain was stale: this ran as a plan of its own
            if result.ok:
                ch = replace(ch, done=ch.done + 1, scene_version=self.scene_version)
            else:
                reason = result.reason or result.error_kind or "failed"
                at = f" at {result.failed_step}" if result.failed_step else ""
                failed = {"step": ch.done + 1, "kind": prepared.plan.kind, "reason": reason + at}
                ch = replace(ch, failed=failed)
            self.chain = ch
        if ch.failed is not None:
            msg = f"chain stopped at step {ch.failed['step']}: {ch.failed['reason']}"
        else:
            msg = f"chain step {ch.done}/{len(ch.steps)} done"
        self._emit("chain", "execute", msg, chain=ch)
        return ch.next_step if self._busy != "execute_chain" else None

    def _do_propose_objects(self) -> list[Selection]:
        """Geometric object proposals (no language model needed): clusters on the table."""
        from splat.proposals import propose_objects

        with self.scene_lock:
            proposals = propose_objects(self.scene)
        with self._lock:
            self.proposals = proposals
        self._emit(
            "proposals", "propose_objects", f"{len(proposals)} proposals", proposals=proposals
        )
        return proposals

    def _do_select_proposal(self, index: int) -> QueryResult:
        """Make proposal ``index`` the selected object (what clicking it in the UI does)."""
        props = getattr(self, "proposals", None) or []
        if not 0 <= index < len(props):
            raise VerbRefusedError(f"select_proposal: no proposal {index}; propose objects first")
        result = QueryResult(f"proposal {index}", "", props[index], None, (), self.scene_version)
        with self.scene_lock:  # an accepted proposal joins the object list
            s = self.scene
            s.objects = listed(s.objects, props[index].indices, "", s.means, "proposal")
        with self._lock:
            self.query_result = result
            self.grasps = None
            self.prepared = None
        self._emit("selection", "select_proposal", "selected", result=result)
        self._emit("grasps", None, "cleared", result=None)
        return result

    def _do_move_object(self, name: str, T: Any = None, duration_s: float = 2.0) -> np.ndarray:
        """Simulator only: move object ``name`` as a person would (default: 8 cm, 45°)."""
        move = self.source.move_object
        if move is None:
            raise VerbRefusedError(f"move_object: {self.source.description} is not simulated")
        if T is None:
            from scipy.spatial.transform import Rotation

            T = np.eye(4)
            T[:3, :3] = Rotation.from_euler("z", 45, degrees=True).as_matrix()
            T[:3, 3] = (0.0, 0.08, 0.0)
        move(name, np.asarray(T, dtype=np.float64), duration_s=duration_s)
        return np.asarray(T)

    def _do_save(self, path: str) -> Path:
        from splat.ply import save_scene

        with self.scene_lock:
            return save_scene(self.scene, path)

    def _do_load(self, path: str) -> GaussianScene:
        from splat.ply import load_scene

        scene = load_scene(path).to(self.config.device)
        with self.scene_lock:
            self.scene = scene
            self.build_report = None
        self._reset_selection()
        self._scene_changed(f"loaded {path}")
        self._warm_query()
        self._emit("scene", "load", f"loaded {path}")
        return scene

    # ------------------------------------------------------------------ tracking
    def _do_track_start(self) -> dict:
        from app.tracking import TrackingSession

        qr = self.query_result
        if qr is None or qr.object.empty:
            raise VerbRefusedError("track_start: select an object first (query)")
        frames = self.source.live_frames()
        with self.scene_lock:
            mask = qr.object.mask(len(self.scene))
            session = TrackingSession(
                self.scene, mask, self.config.track, name=qr.object_text, lock=self.scene_lock
            )
            points = session.start(frames)
        if sum(points.values()) == 0:
            raise RuntimeError(
                f"track_start: no trackable points on {qr.object_text!r} in cameras "
                f"{list(points)} (is it visible?)"
            )
        self._track = session
        self._moved_region = None  # the tracked move is the one to re-optimise
        self._track_stop.clear()
        # Views split the object off at its pose now, before the first step moves it.
        self._emit(
            "track", "track_start", f"tracking {qr.object_text}", info=session.info.as_dict()
        )
        self._track_thread = threading.Thread(
            target=self._track_loop, args=(session,), name="engine-track", daemon=True
        )
        self._track_thread.start()
        return session.info.as_dict()

    def _track_loop(self, session: TrackingSession) -> None:
        """Steps at ``track_rate_hz`` at most until stopped, then the session's last look."""
        period = 1.0 / max(self.config.track_rate_hz, 1e-3)
        info = session.info
        while not self._track_stop.is_set():
            t0 = time.perf_counter()
            try:
                frames = self.source.live_frames(session.camera_names)
            except NoFrameError as e:  # a stalled camera: hold the pose, wait for frames
                session.no_frame(f"no frame: {e}")
                self._emit("track", None, "lost", info=info.as_dict(), moved=False)
                self._track_stop.wait(max(0.0, period - (time.perf_counter() - t0)))
                continue
            try:
                step = session.step(frames)
            except Exception as e:
                session.fail(f"{type(e).__name__}: {e}")
                self._emit("track", None, info.reason, info=info.as_dict())
                break
            if session.last_moved:
                with self._lock:  # old plans point at where the object was
                    self.prepared = None
            self._emit("track", None, step.status, info=info.as_dict(), moved=step.status == "ok")
            self._track_stop.wait(max(0.0, period - (time.perf_counter() - t0)))
        if info.status != "error":
            try:
                found = session.stop(lambda: self.source.live_frames(session.camera_names))
            except Exception as e:
                session.fail(f"settle: {type(e).__name__}: {e}")
                found = None
            if found is not None and found.accepted:
                with self._lock:
                    self.prepared = None
                self._emit("track", None, "settled", info=info.as_dict(), moved=True)
        if session.moved:
            self._scene_changed(f"tracked {info.object} moved")
            with self._lock:
                self.grasps = None
        session.finish()
        self._emit("track", None, "tracking stopped", info=info.as_dict())

    def _do_refine(self) -> dict:
        if self._moved_region is not None:  # the robot moved something last
            out = self._refine_region()
            if out is None:
                raise VerbRefusedError("refine: no live frames, or the scene changed since")
            self._scene_changed("refined the region the robot changed")
            return out
        session = self._track
        if session is None:
            raise VerbRefusedError(
                "refine: nothing was moved; track a moved object, or place one, first"
            )
        frames = self.source.live_frames()
        with self.scene_lock:
            if len(session.mask) != len(self.scene):
                raise VerbRefusedError("refine: the scene changed since tracking; track again")
            report = session.refine(self.scene, frames, self.config.splat)
        self._reset_selection()
        self._scene_changed("refined the moved region")
        out = asdict(report) if hasattr(report, "__dataclass_fields__") else dict(report)
        self._emit("scene", "refine", "refined", report=out)
        return out


# The task verbs' planners (Engine methods), each (start, **kwargs) -> Plan.
_PLANNERS = {
    "plan_grasp": "_plan_grasp_at",
    "plan_place": "_plan_place_at",
    "plan_place_on": "_plan_place_on_at",
    "plan_put_back": "_plan_put_back_at",
    "plan_release": "_plan_release_at",
    "plan_home": "_plan_home_at",
    "plan_open_drawer": "_plan_open_drawer_at",
    "plan_close_drawer": "_plan_close_drawer_at",
}

_PLAN_VERB = {
    "grasp": "plan_grasp",
    "drawer": "plan_open_drawer",
    "place": "plan_place",
    "reset": "plan_put_back",
    "release": "plan_release",
}


def _hand_refusal(verb: str, held: Held | None, label: str | None = None) -> str | None:
    """Why ``verb`` cannot run with the hand as it is, or None."""
    label = label or verb
    if verb in _GRASPING and held is not None:
        return f"{label}: the hand holds {held.name}: place or release it first"
    if verb in _NEEDS_HELD and held is None:
        return f"{label}: the hand is empty: grasp something first"
    return None


def _refuse_for_hand(verb: str, held: Held | None) -> Held | None:
    why = _hand_refusal(verb, held)
    if why:
        raise VerbRefusedError(why)
    return held


def _hand_text(held: Held | None) -> str:
    return "the hand is empty" if held is None else f"the hand holds {held.name}"


def _finite(verb: str, name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{verb}: {name}={value!r} is not a number") from None
    if not np.isfinite(v):
        raise ValueError(f"{verb}: {name}={value!r} is not a finite number")
    return v


def _drawer_after(plan: Plan, drawer: dict | None) -> dict | None:
    """The drawer's known state after ``plan`` ran: a pull records the grasp, the handle's
    normal and the opening; a push by the whole opening closes it."""
    if plan.kind != "drawer":
        return drawer
    from robot_io.plans import Close

    d = float(plan.meta["distance_m"])
    if d < 0:
        opening = (drawer or {}).get("opening_m", 0.0) + d
        return None if opening < 1e-3 else {**drawer, "opening_m": opening}
    approach = next(m for m in plan.moves if m.label == "approach")
    close = next(s for s in plan.steps if isinstance(s, Close))
    return {
        "T_world_grasp": plan.T_world_base @ approach.T_base_ee,
        "width_m": close.expected_width_m,
        "n_world": np.asarray(plan.meta["n_world"]),
        "opening_m": d,
        "face_m": plan.meta.get("face_m"),  # the bar's outer face beyond the grasp, or None
        "plan": plan.content_hash(),  # the pull (its sliding Gaussians: Engine._slide_masks)
    }


def _drawer_holds(drawer: dict | None, mask: Any) -> dict | None:
    """The opened ``drawer`` after an object (``mask`` [N] bool, its Gaussians) was put in
    it: what is inside slides with the drawer when it is pushed shut."""
    if drawer is None or mask is None:
        return drawer
    inside = drawer.get("contents")
    if inside is not None and len(inside) == len(mask):
        mask = inside | mask.to(inside.device)
    return {**drawer, "contents": mask}


def _step_no(value: Any) -> str:
    """A 0-based step index as the operator counts it (1-based), whatever was sent."""
    return str(value + 1) if isinstance(value, int) else repr(value)


def _grown(mask: Any, added: int) -> Any:
    """``mask`` [N] bool for a scene that grew by ``added`` Gaussians at its end."""
    import torch

    return torch.cat([mask, torch.zeros(added, dtype=torch.bool, device=mask.device)])


def _without_time(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "seconds"}


def _check_approved_plan(prepared: PreparedPlan | None, plan_hash: Any) -> None:
    """Refuse an approval that does not name the prepared plan (what the operator saw)."""
    if prepared is None:
        return  # the worker refuses it, unless a queued plan_grasp prepares one first
    if not isinstance(plan_hash, str) or prepared.plan_hash != plan_hash.strip():
        named = plan_hash[:12] if isinstance(plan_hash, str) and plan_hash else "(none)"
        raise VerbRefusedError(
            f"execute: the plan changed since you looked: you approved plan {named}, the plan "
            f"now is {prepared.plan_hash[:12]}; look at the plan on screen and approve again"
        )


def _done_message(verb: str, result: Any) -> str:
    if verb == "scan":
        return f"scanned {len(result)} frames"
    if verb == "build" and isinstance(result, GaussianScene):
        return f"built {len(result):,} Gaussians"
    if verb == "query" and isinstance(result, QueryResult):
        s = result.summary()
        if result.reason:
            return f"query: {result.reason}"
        part = f", part {s['part_count']}" if s["part_count"] is not None else ""
        which = f" (instance {s['instance']} of {len(s['instances'])})" if "instances" in s else ""
        return f"selected {s['object_count']} Gaussians of {s['object']!r}{which}{part}"
    if verb == "propose_grasps" and isinstance(result, GraspResult):
        return f"{len(result.grasps)} grasps" if result.grasps else f"no grasp: {result.reason}"
    if verb.startswith("plan_") and isinstance(result, PreparedPlan):
        return f"{result.plan.kind} plan {result.plan_hash[:12]} ready: approve to execute"
    if verb == "plan_chain" and isinstance(result, list):
        return f"{len(result)} plans ready: approve the chain, or each step on its own"
    if verb == "save" and isinstance(result, Path):  # the scene's .ply in its folder
        return f"saved the scene to {result.parent}"
    if verb == "execute_chain" and isinstance(result, ChainResult):
        if result.ok:
            return f"chain {result.chain_hash[:12]}: every step executed"
        return f"chain {result.chain_hash[:12]} stopped at {result.reason}"
    if verb == "execute" and isinstance(result, ExecutionResult):
        if result.ok and result.kind != "grasp":
            return f"executed the {result.kind} plan"
        if result.ok:
            return f"executed: lifted {result.lift_m or 0:.3f} m and held {result.held_s:.1f} s"
        return f"execution failed: {result.reason}"
    return f"{verb} done"
