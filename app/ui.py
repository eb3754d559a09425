"""The operator's web app: a thin viser view over one :class:`app.engine.Engine`.

Everything a browser shows lives in one scene tree (``/world/robot``, ``/world/cameras``,
``/world/splats``, ``/world/objects/<name>/splats`` while tracked, ``/world/selection/...``,
``/world/grasps/<k>``) and one shared panel, so that every client sees the same state.
Three pieces are each client's own: the operator unlock (the passcode field, checked here on
the server, with a back-off after wrong ones; one client holds the controls at a time,
:mod:`app.command_lock`), the Approve buttons, made anew for every plan (and for every
chain and the step it would start from) so that a press names what its page showed, and
the motion preview of the plan shown (``/world/preview``, :mod:`app.plan_ghost`), which
each client scrubs and plays on its own. The
task chain's queue is the operator's, kept here; planning and running it are the engine's
verbs (``plan_chain``, ``execute_chain``). A client that has not unlocked is a
viewer: every shared control but Stop robot refuses it, and :mod:`app.gui_guard` drops its
changes to shared inputs (and any update that is not a fitting value) before viser applies
them. Save and Load stay inside the scenes folder (:mod:`app.scene_store`).

UI callbacks only record intent: they call :meth:`Engine.submit`, which queues a verb on
the engine's worker and returns at once (or refuses with a reason, shown to that client).
The engine's events come back on its worker or tracker thread and update the handles;
big data (the Gaussians) is sent once per change: an object that tracking or the hand
moves is split off into its own node, whose pose alone is sent, and which stays (posed as
the engine left the object) until the next full redraw merges it back. The Query button
names the words it runs and is made anew when they change (:class:`QueryPress`).
"""

from __future__ import annotations

import colorsys
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.command_lock import CommandLock
from app.engine import Engine, Event, VerbRefusedError
from app.gui_guard import NOT_YOURS, guard_gui_updates, send_value
from app.history import HistoryLog, RefusalBudget, history_md
from app.motion_preview import preview_words
from app.operator_words import (
    count_words,
    plan_duration_s,
    plan_goal,
    plan_headline,
    plan_steps_md,
    reason_words,
    verb_name,
    verb_running,
)
from app.passcode import UnlockLimitConfig, UnlockLimiter, passcode_matches
from app.plan_ghost import PlanGhosts
from app.scene_store import DEFAULT_ROOT, SceneNameError, SceneStore
from app.viewer import (
    LiveJoints,
    StatusPanel,
    add_camera_frusta,
    add_robot,
    add_table,
    set_initial_camera,
)

log = logging.getLogger(__name__)

OBJECT_TINT = np.array([0.15, 0.55, 1.0])  # selected object's Gaussians, blended in
PART_TINT = np.array([1.0, 0.35, 0.05])  # the selected part
CHOSEN_GRASP_COLOR = (40, 120, 255)
# What each colour in the 3-D view means (the Scene folder's legend).
LEGEND_MD = (
    "**colours**: selected object: blue points; its part: orange points; grippers: green "
    "(best score) to red, with their rank, the chosen one blue; object proposals: cyan boxes; "
    "the motion preview: a grey ghost arm, red marks where it comes near something; scan "
    "cameras: blue (wrist), orange (fixed)"
)


@dataclass(frozen=True)
class UIConfig:
    """What the operator page shows and who may act."""

    # The operator passcode; None = every client is an operator (only sensible on loopback).
    passcode: str | None = None
    title: str = "GraspSplats"
    # Grasps drawn as grippers, best first, each with its rank (the best solid, the rest
    # faint): 28 drawn at once overlapped in one blob over the mug.
    max_grasps_drawn: int = 5
    # Gaussians outside the arm's workspace box (robot_io.reach.WorkspaceBox, base frame)
    # grown by this margin are hidden until "Show everything" is ticked: the scan's floaters
    # behind the table filled half of the demo's view. With no robot, nothing is hidden [m]
    view_margin_m: float = 0.1
    splat_opacity_min: float = 0.02  # Gaussians fainter than this are not sent
    joint_rate_hz: float = 15.0  # robot pose updates [Hz]
    track_draw_hz: float = 10.0  # most pose updates of a tracked object [Hz]
    history_shown: int = 15  # the History panel's last entries
    scenes_dir: Path = DEFAULT_ROOT  # Save and Load stay inside this folder
    unlock: UnlockLimitConfig = field(default_factory=UnlockLimitConfig)  # passcode back-off


# ---------------------------------------------------------------------------- data
def splat_arrays(
    scene: Any,  # splat.GaussianScene
    *,
    mask: np.ndarray | None = None,  # [N] bool: which Gaussians (None: all)
    colors: np.ndarray | None = None,  # [N, 3] in [0, 1] instead of the scene's
    min_opacity: float = 0.0,
) -> dict[str, np.ndarray]:
    """viser's Gaussian arrays of a scene: centers [M,3], covariances [M,3,3], rgbs [M,3],
    opacities [M,1], and ``index`` [M] into the scene."""
    import torch

    from splat.raster.project import covariance_from_quat_scale

    with torch.no_grad():
        op = scene.opacities.detach().cpu().numpy()
        keep = op >= min_opacity
        if mask is not None:
            keep &= np.asarray(mask, bool)
        idx = np.nonzero(keep)[0]
        t = torch.from_numpy(idx)
        cov = covariance_from_quat_scale(
            scene.quats.detach().cpu()[t], scene.log_scales.detach().cpu()[t]
        ).numpy()
        rgb = scene.colors.detach().cpu().numpy()[idx] if colors is None else colors[idx]
        return {
            "centers": scene.means.detach().cpu().numpy()[idx].astype(np.float32),
            "covariances": cov.astype(np.float32),
            "rgbs": np.clip(rgb, 0.0, 1.0).astype(np.float32),
            "opacities": op[idx, None].astype(np.float32),
            "index": idx,
        }


def score_color(score: float) -> tuple[int, int, int]:
    """Red (0) → yellow → green (1)."""
    s = float(np.clip(score, 0.0, 1.0))
    return (int(255 * min(1.0, 2 * (1 - s))), int(255 * min(1.0, 2 * s)), 40)


def gripper_mesh(
    T_world_grasp: np.ndarray,  # [4, 4]
    opening_m: float,
    gripper: Any,  # grasp.GripperConfig
) -> tuple[np.ndarray, np.ndarray]:  # vertices [V, 3] world, faces [F, 3]
    """The gripper's boxes as one triangle mesh at a grasp pose."""
    from grasp.gripper import box_corners, gripper_boxes

    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    verts, faces = [], []
    opening = float(np.clip(opening_m, 0.0, gripper.max_opening_m))
    for c, h in gripper_boxes(gripper, opening):
        base = 8 * len(verts)
        pw = box_corners(c, h) @ T_world_grasp[:3, :3].T + T_world_grasp[:3, 3]
        verts.append(pw)
        for a, b, cc, d in quads:
            faces.append((base + a, base + b, base + cc))
            faces.append((base + a, base + cc, base + d))
    return np.concatenate(verts).astype(np.float32), np.asarray(faces, np.int32)


def table_point(
    ray_origin: Any,  # [3] world
    ray_direction: Any,  # [3] world
    height_m: float,  # the table top's z
) -> tuple[float, float] | None:
    """Where a click's ray meets the table top (x, y) [m]; None if it points away from it."""
    o = np.asarray(ray_origin, np.float64)
    d = np.asarray(ray_direction, np.float64)
    if o.shape != (3,) or d.shape != (3,) or not (np.isfinite(o).all() and np.isfinite(d).all()):
        return None
    if abs(d[2]) < 1e-9:
        return None
    t = (height_m - o[2]) / d[2]
    if t <= 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def _plan_kind(prepared: Any) -> str:
    plan = getattr(prepared, "plan", None)
    return f"{plan.kind} plan" if plan is not None else "plan"


def _steps_md(prepared: Any) -> str:
    """A prepared plan's steps as a list that wraps in the panel (or its description)."""
    if prepared.plan is None:
        return prepared.description
    return plan_steps_md(prepared.plan)


def _proposal_name(qr: Any) -> str:
    """ "object proposal 5 (1,234 Gaussians)" for a selection made by clicking a proposal."""
    number = qr.object_text.removeprefix("proposal ")
    name = f"object proposal {int(number) + 1}" if number.isdigit() else qr.object_text
    return f"{name} ({len(qr.object):,} Gaussians)"


def _hand_text(hand: dict | None) -> str:
    if not hand or not hand.get("holding"):
        return "hand: empty"
    return f"hand: holds **{hand['holding']}** (place, put back or release it)"


# The steps a chain can queue (the "Chain step" choices), each one of the engine's plan_* verbs.
CHAIN_STEPS = {
    "Open drawer": "plan_open_drawer",
    "Pick (the chosen grasp)": "plan_grasp",
    "Place at x, y": "plan_place",
    "Place on (the text)": "plan_place_on",
    "Put back": "plan_put_back",
    "Release": "plan_release",
    "Close drawer": "plan_close_drawer",
    "Home": "plan_home",
}
MAX_CHAIN_STEPS = 12  # the longest chain the page queues


def _chain_text(
    queue: list[tuple[str, dict, str]],  # (verb, kwargs, what the operator reads)
    chain: Any,  # app.engine.PreparedChain or None
    planned_queue: list | None,  # the queue as it was when the chain was planned
    blocker: str | None,  # why the chain cannot run now (Engine.chain_refusal)
    running: bool,  # the engine is running the chain now
) -> str:
    """The chain panel: the queued steps, then the planned chain's plans and where it is."""
    lines = ["**chain** queued: " + (" → ".join(t for _, _, t in queue) if queue else "none")]
    if chain is None:
        return "\n\n".join(lines)
    n = len(chain.steps)
    lines.append(
        f"planned chain `{chain.chain_hash[:12]}` ({n} steps): approve it once (Approve chain), "
        "or each step on its own (Approve & execute, the plan under Grasps)"
    )
    if planned_queue is not None and planned_queue != queue:
        lines.append("the queue changed since this chain was planned: plan the chain again")
    failed = (chain.failed or {}).get("step")
    for k, p in enumerate(chain.steps):
        if k < chain.done:
            mark = "done"
        elif failed == k + 1:
            mark = "**failed**"
        elif failed is not None:
            mark = "not run"
        else:
            mark = "running" if running and k == chain.done else ("next" if k == chain.done else "")
        goal = plan_goal(p.plan) if p.plan is not None else p.description
        lines.append(f"**step {k + 1}: {goal}** (plan `{p.plan_hash[:12]}`) {mark}")
        lines.append(_steps_md(p))
    if chain.failed is not None:
        f = chain.failed
        rest = {n - 1: f" (step {n} did not run)", n: ""}.get(
            f["step"], f" (steps {f['step'] + 1}–{n} did not run)"
        )
        lines.append(f"**stopped at step {f['step']} ({f['kind']}): {f['reason']}**{rest}")
    elif chain.done == n:
        lines.append("**every step executed**")
    elif blocker and not running:
        lines.append(f"cannot run: {blocker.removeprefix('execute_chain: ')}")
    return "\n\n".join(lines)


@dataclass(frozen=True)
class QueryPress:
    """The query's fields as the server holds them (at a Query press: as they were when the
    press arrived).

    viser 1.1.1's page sends every GUI message through one sender that sends one per 50 ms
    and keeps only the latest pending one: a press within 50 ms of a keystroke replaces the
    keystroke's message, which the server then never hears, and no server can tell. So the
    Query button names the words the server holds ("Query 'mug' / 'handle'") and is made
    anew whenever they change, as Approve is for each plan: a press runs the words of the
    button pressed, and a press of a button drawn for other words is refused (the page
    sends that client the fields as the server holds them). The press is read on the event
    loop in message order (app.gui_guard's ``on_seen``): an edit that arrives after it
    never leaks into the query, whose callback runs later on viser's thread pool."""

    object: str
    part: str
    negatives: str  # as typed: comma-separated
    thresholds: tuple[float, float]  # (object, part)
    instance: int | None = None  # which of several instances; None: ask

    def label(self) -> str:
        """The Query button's label: the words it runs."""
        if not self.object.strip():
            return "Query (type an object)"
        words = f"Query '{self.object}'" + (f" / '{self.part}'" if self.part else "")
        words += f", not '{self.negatives}'" if self.negatives.strip() else ""
        return words + (f" (instance {self.instance})" if self.instance is not None else "")


@dataclass
class _Split:
    """An object's Gaussians drawn in their own node, so that tracking or the hand moves the
    node's pose instead of sending the Gaussians again. ``splats`` holds them as they were
    at the split, under the frame ``root`` posed by ``T``, the motion since; a ride or track
    that begins later moves on from ``base``, the pose it found. ``active``: something moves
    it now; otherwise it stays as it is until the next full redraw merges it back."""

    mask: np.ndarray  # [N] bool: its Gaussians in the scene
    root: str  # the frame's scene path, /world/objects/<name>
    frame: Any  # viser FrameHandle
    splats: Any  # viser GaussianSplatHandle, a child of the frame
    T: np.ndarray = field(default_factory=lambda: np.eye(4))  # [4, 4] the frame's pose
    base: np.ndarray = field(default_factory=lambda: np.eye(4))  # [4, 4] at this motion's start
    active: bool = True


# ---------------------------------------------------------------------------- the app
class OperatorUI:
    """The operator page for ``engine`` on ``server``; see the module docstring."""

    def __init__(
        self,
        server: viser.ViserServer,
        engine: Engine,
        config: UIConfig = UIConfig(),
        *,
        history: HistoryLog | None = None,  # the run's log (None: no History panel)
    ):
        self.server = server
        self.engine = engine
        self.config = config
        self.history = history
        self._refusal_budget = RefusalBudget()  # a client's refusals in the log, at most
        self.store = SceneStore(Path(config.scenes_dir))
        self._lock = threading.RLock()
        self._command = CommandLock()  # the one client that holds the operator controls
        self._limiter = UnlockLimiter(config.unlock)
        # client id -> its Approve button, the plan hash it approves, and what it names
        self._approve_buttons: dict[int, tuple[Any, str | None, str]] = {}
        # client id -> its Approve chain button, the (chain hash, next step) it approves, ...
        self._chain_buttons: dict[int, tuple[Any, tuple[str, int] | None, str]] = {}
        self._approve_folders: dict[int, Any] = {}  # client id -> its own "Approve" folder
        self._retired_approvals: dict[str, str] = {}  # removed button's uuid -> what it named
        # The operator's queued chain steps (verb, kwargs, text), and the queue as planned
        self._chain_queue: list[tuple[str, dict, str]] = []
        self._planned_queue: list[tuple[str, dict, str]] | None = None
        self._splats = None
        self._splat_index: np.ndarray | None = None
        self._split: _Split | None = None  # an object drawn in its own node
        self._selection: Any = None  # the selection drawn (app.engine.QueryResult)
        self._selection_nodes: list[Any] = []
        self._grasp_nodes: list[Any] = []
        self._grasp_labels: list[Any] = []  # each drawn gripper's rank, "#k"
        self._frusta: list[Any] = []
        self._proposal_nodes: list[Any] = []
        self._last_track_draw = 0.0
        # On the event loop for every GUI message: a lock of its own, never held for long.
        self._press_lock = threading.Lock()
        self._query_presses: dict[int, QueryPress] = {}  # client id -> its unread press
        self._retired_queries: dict[str, str] = {}  # a removed Query button's uuid -> label
        self._query_ran: QueryPress | None = None  # the fields of the last query submitted
        self._saved_path: str | None = None  # where the last Save or Load was sent
        self._plan_goals: dict[str, str] = {}  # plan hash -> its goal, as shown
        self._running_goal: str | None = None  # the goal of the motion approved last
        self._closed = False

        set_initial_camera(server)
        gui = server.gui
        self.status = StatusPanel(server, title=config.title)
        self.overlay_md = gui.add_markdown("view: nothing drawn yet")
        self.source_md = gui.add_markdown(f"source: {engine.source.description}")
        self.role_note = gui.add_markdown(self._role_text())

        with gui.add_folder("Scene"):
            self.scan_button = gui.add_button("Scan", icon=viser.Icon.CAMERA)
            self.build_button = gui.add_button("Build Gaussians", icon=viser.Icon.CUBE)
            self.cancel_button = gui.add_button("Cancel", icon=viser.Icon.X)
            self.show_splats = gui.add_checkbox("Show Gaussians", True)
            self.show_all = gui.add_checkbox(
                "Show everything",
                False,
                hint="also the Gaussians outside the arm's workspace (floaters, the floor)",
            )
            self.show_frusta = gui.add_checkbox("Show scan cameras", False)
            self.pca_view = gui.add_checkbox("PCA feature view", False)
            self.legend_md = gui.add_markdown(LEGEND_MD)
            self.save_name = gui.add_text(
                "Save as", "scene", hint=f"a name; scenes are saved in {self.store.root}"
            )
            self.save_button = gui.add_button("Save scene", icon=viser.Icon.DEVICE_FLOPPY)
            self.saved_scenes = gui.add_dropdown("Saved scene", self._scene_options())
            self.load_button = gui.add_button("Load scene", icon=viser.Icon.FOLDER_OPEN)
        self.query_folder = gui.add_folder("Query")
        with self.query_folder:
            self.object_text = gui.add_text("Object", "", hint="what to grasp, e.g. mug")
            self.part_text = gui.add_text("Part", "", hint="which part, e.g. handle (optional)")
            self.negatives_text = gui.add_text(
                "Negatives", "", hint="comma-separated words that must not match"
            )
            q = engine.config.query
            self.object_threshold = gui.add_slider(
                "Object threshold", 0.0, 1.0, 0.01, q.object_threshold
            )
            # Each slider's histogram of the last query's scores, the threshold marked
            # (app.score_histogram); moving the slider recounts what it keeps.
            self.object_histogram = gui.add_html("")
            self.part_threshold = gui.add_slider("Part threshold", 0.0, 1.0, 0.01, q.part_threshold)
            self.part_histogram = gui.add_html("")
            self.instance_number = gui.add_number(
                "Instance", -1, min=-1, step=1, hint="-1: ask when the object matches several"
            )
            self._query_at = self._query_fields()  # the words the Query button runs
            self.query_button = gui.add_button(self._query_at.label(), icon=viser.Icon.SEARCH)
            self.proposals_button = gui.add_button("Object proposals (click one)")
            self.selection_md = gui.add_markdown("selection: none")
        self.grasps_folder = gui.add_folder("Grasps")
        with self.grasps_folder:
            self.propose_button = gui.add_button("Propose grasps", icon=viser.Icon.HAND_GRAB)
            self.grasp_choice = gui.add_dropdown("Grasp", ["(none)"], initial_value="(none)")
            self.card_md = gui.add_markdown("")  # the chosen grasp's card (app.grasp_card)
            self.plan_md = gui.add_markdown("plan: none")
            self.stop_button = gui.add_button("Stop robot", icon=viser.Icon.HAND_STOP)
            self.execution_md = gui.add_markdown("execution: none")
        # Each client's own "Approve" folder goes between these two (see _refresh_approval).
        self.task_folder = gui.add_folder("Next steps")
        with self.task_folder:
            self.hand_md = gui.add_markdown("hand: empty")
            self.place_xy = gui.add_vector2(
                "Place at x, y [m]",
                (0.5, 0.0),
                step=0.005,
                hint="world frame; or shift+click a point on the table in the 3-D view",
            )
            self.place_keep_yaw = gui.add_checkbox("Keep the object's yaw", True)
            self.place_yaw = gui.add_slider("Yaw [deg]", -180.0, 180.0, 5.0, 0.0)
            self.place_button = gui.add_button("Plan place", icon=viser.Icon.ARROW_DOWN)
            self.place_on_text = gui.add_text(
                "Place on", "", hint="what to put it on or in, e.g. pan, plate, drawer"
            )
            self.place_on_button = gui.add_button("Plan place on", icon=viser.Icon.ARROW_DOWN)
            self.put_back_button = gui.add_button("Plan put back", icon=viser.Icon.ARROW_BACK_UP)
            self.release_button = gui.add_button("Plan release", icon=viser.Icon.HAND_FINGER)
            self.home_button = gui.add_button("Plan home", icon=viser.Icon.HOME)
            self.drawer_m = gui.add_slider("Drawer distance [m]", 0.02, 0.25, 0.01, 0.12)
            self.open_drawer_button = gui.add_button("Plan open drawer")
            self.close_drawer_button = gui.add_button("Plan close drawer")
        self.chain_folder = gui.add_folder("Task chain")
        with self.chain_folder:
            names = list(CHAIN_STEPS)
            self.chain_step = gui.add_dropdown(
                "Chain step",
                names,
                initial_value=names[0],
                hint="a pick takes the chosen grasp, a place the place point, a drawer the "
                "drawer distance, as they are when the step is added",
            )
            self.chain_add_button = gui.add_button("Add step", icon=viser.Icon.PLUS)
            self.chain_undo_button = gui.add_button("Remove last step", icon=viser.Icon.BACKSPACE)
            self.chain_clear_button = gui.add_button("Clear chain", icon=viser.Icon.TRASH)
            self.chain_plan_button = gui.add_button("Plan chain", icon=viser.Icon.LIST_CHECK)
            self.chain_md = gui.add_markdown(_chain_text([], None, None, None, False))
        self.tracking_folder = gui.add_folder("Tracking")
        with self.tracking_folder:
            self.track_toggle = gui.add_checkbox("Track displacements", False)
            self.track_md = gui.add_markdown("tracking: off")
            self.refine_button = gui.add_button("Re-optimise changed region")
            if engine.movable_objects:
                names = list(engine.movable_objects)
                self.move_object = gui.add_dropdown("Object to move (sim)", names)
                self.move_button = gui.add_button("Move it like a person would (sim)")
                self.move_button.on_click(self._on_move)
        self.history_folder = gui.add_folder("History")
        with self.history_folder:
            self.history_md = gui.add_markdown("history: not kept (no run folder)")
            if history is not None:
                self.export_button = gui.add_button(
                    "Export run (the scene, beside the log and the plans' pictures)",
                    icon=viser.Icon.DOWNLOAD,
                )
                self.export_button.on_click(self._on_export)
        self._history_lock = threading.Lock()  # the panel shows the log's latest state last
        # Each client's own motion preview, after the Grasps folder and before Approve.
        self.ghosts = PlanGhosts(
            server, order=(self.grasps_folder.order + self.task_folder.order) / 2
        )

        self._wire()
        # Shared inputs are the operator's: a viewer's change never reaches viser.
        guard_gui_updates(
            gui,
            may_change=lambda cid, h: h._impl.is_button or self.is_operator(cid),
            on_refused=self._on_refused_update,
            on_seen=self._on_gui_message,
            on_applied=self._on_gui_applied,
        )
        self.table = None
        table = engine.table
        if table is not None:
            self.table = add_table(
                server,
                center_xy_m=table.center_xy_m,
                size_xy_m=table.size_xy_m,
                height_m=table.height_m,
                color=table.color,
            )
        self.robot = self.joints = None
        if engine.source.read_q() is not None:
            self.robot = add_robot(
                server, T_world_base=engine.source.T_world_base, q=engine.source.read_q()
            )
            self.joints = LiveJoints(
                self.robot, engine.source.read_q, rate_hz=config.joint_rate_hz
            ).start()
        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)
        engine.add_listener(self._on_event)
        if history is not None:
            history.add_listener(lambda _entry: self._show_history())
            self._show_history()
        self.status.set("idle")

    # ------------------------------------------------------------------ roles
    def _role_text(self) -> str:
        if self.config.passcode is None:
            return "every client may operate the robot (no passcode set)"
        return (
            "viewers may inspect; every control but Stop robot is the operator's "
            "(unlock with the passcode)"
        )

    def is_operator(self, client_id: int | None) -> bool:
        if client_id is None:
            return False  # the server's own assignments are not a client's intent
        if self.config.passcode is None:
            return True
        return self._command.holds(client_id)

    def client_address(self, client_id: int) -> str:
        """The client's network address, as the websocket saw it (for the unlock log)."""
        try:
            conn = self.server._websock_server._live_connections[client_id]
            host = conn.remote_address[0]
        except (AttributeError, KeyError, IndexError, TypeError):
            return "unknown"
        return str(host)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        guard_gui_updates(
            client.gui,
            may_change=lambda cid, h: cid == client.client_id,  # its own fields
            on_refused=self._on_refused_update,
            on_unknown=self._on_unknown_input,
        )
        if self.config.passcode is not None:
            self._add_unlock(client)
        self.ghosts.client_joined(client.client_id)
        self._refresh_approval(client, self.engine.prepared)
        self._refresh_chain_button(client)

    def _add_unlock(self, client: viser.ClientHandle) -> None:
        with client.gui.add_folder("Operator", order=-1):
            field = client.gui.add_text("Operator passcode", "")
            button = client.gui.add_button("Unlock operator controls", icon=viser.Icon.LOCK_OPEN)
            release_button = client.gui.add_button(
                "Release operator controls", icon=viser.Icon.LOCK
            )
            role = client.gui.add_markdown("role: viewer")

        def unlock(event) -> None:
            if event.client_id != client.client_id:
                return
            where = self.client_address(client.client_id)
            wait = self._limiter.wait_s(where)
            if wait > 0:
                role.content = f"role: viewer (too many wrong passcodes; wait {wait:.0f} s)"
                self._notify(client, "Operator", f"too many wrong passcodes: wait {wait:.0f} s")
                return
            typed, field.value = field.value, ""
            if passcode_matches(typed, self.config.passcode):
                self._limiter.succeeded(where)
                holder = self._command.acquire(client.client_id, where)
                if holder.client_id != client.client_id:
                    held = f"operator controls are held by {holder.describe()}"
                    role.content = f"role: viewer ({held})"
                    log.info("client %s at %s unlocked, but %s", client.client_id, where, held)
                    self._notify(
                        client, "Operator", f"{held}; they release them with Release or by leaving"
                    )
                    return
                role.content = "role: **operator**"
                log.info("operator controls unlocked by client %s at %s", client.client_id, where)
                self._notify(client, "Operator", "operator controls unlocked", color="green")
                return
            wait = self._limiter.failed(where)
            log.warning(
                "wrong operator passcode from %s (client %s), %d wrong so far%s",
                where,
                client.client_id,
                self._limiter.failures(where),
                f"; next try in {wait:.0f} s" if wait else "",
            )
            note = f"; wait {wait:.0f} s before the next try" if wait else ""
            role.content = f"role: viewer (wrong passcode{note})"
            self._notify(client, "Operator", f"wrong passcode{note}")

        def release(event) -> None:
            if event.client_id != client.client_id:
                return
            if self._command.release(client.client_id):
                role.content = "role: viewer"
                log.info("operator controls released by client %s", client.client_id)
                self._notify(client, "Operator", "operator controls released")

        button.on_click(unlock)
        release_button.on_click(release)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        if self._command.release(client.client_id):
            log.info("operator controls freed: client %s left", client.client_id)
        with self._lock:
            self._approve_buttons.pop(client.client_id, None)
            self._chain_buttons.pop(client.client_id, None)
            self._approve_folders.pop(client.client_id, None)
        with self._press_lock:
            self._query_presses.pop(client.client_id, None)
        self.ghosts.client_left(client.client_id)

    def _client(self, client_id: int) -> viser.ClientHandle | None:
        return self.server.get_clients().get(client_id)

    def _on_refused_update(self, client_id: int, handle: Any, why: str) -> None:
        client = self._client(client_id)
        if client is None:
            return
        send_value(client, handle)  # its field shows what the server holds again
        label = getattr(handle, "label", "this input")
        title, body = "Refused", f"{label!r}: {why}"
        if not self.is_operator(client_id) and why == NOT_YOURS:
            title, body = (
                "Not allowed",
                f"{label!r}: only the operator may change the shared controls; unlock "
                "operator controls with the passcode",
            )
        self._record_refusal(client_id, "change_input", body, "input")
        self._notify(client, title, body)

    def _on_unknown_input(self, client_id: int, uuid: str) -> None:
        with self._lock:
            named = self._retired_approvals.get(uuid)
        client = self._client(client_id)
        if named is not None and client is not None:
            why = (
                f"the plan changed since you looked: {named} is no longer the plan; look at "
                "the plan on screen and approve again"
            )
            self._record_refusal(client_id, "execute", why, "approval")
            self._notify(client, "Refused", why)

    # ------------------------------------------------------------------ approval
    def _refresh_approval(self, client: viser.ClientHandle, prepared: Any) -> None:
        """Give ``client`` an Approve button bound to ``prepared``'s hash (or a disabled one).

        The button is made anew for every plan, so a press names the plan the page showed
        beside it: a press of a button drawn for an older plan reaches a removed button, or
        carries that plan's hash, and the engine refuses it."""
        plan_hash = None if prepared is None else prepared.plan_hash
        label = "Approve & execute" + ("" if plan_hash is None else f" plan {plan_hash[:12]}")
        named = "" if plan_hash is None else f"plan {plan_hash[:12]}"
        self._swap_button(client, self._approve_buttons, plan_hash, label, named, self._on_approve)

    def _refresh_chain_button(self, client: viser.ClientHandle) -> None:
        """Give ``client`` an Approve chain button bound to the chain's hash and next step
        (disabled while the chain cannot run), made anew for each, like Approve."""
        eng, key = self.engine, None
        chain = eng.chain
        if chain is not None and eng.chain_refusal() is None and not self._chain_running():
            key = (chain.chain_hash, chain.done)
        named = ""
        if key is not None:
            named = f"chain {key[0][:12]}" + (f" from step {key[1] + 1}" if key[1] else "")
        label = "Approve " + (named or "chain") + " & execute"
        self._swap_button(
            client, self._chain_buttons, key, label, named, self._on_approve_chain, order=1.0
        )

    def _swap_button(
        self,
        client: viser.ClientHandle,
        buttons: dict,
        key: Any,
        label: str,
        named: str,
        on_press: Callable[[Any, int, Any], None],
        order: float = 0.0,
    ) -> None:
        """``client``'s button in ``buttons`` bound to ``key`` (disabled for None), in its own
        Approve folder; a button for another key is removed and remembered as retired."""
        with self._lock:
            old, old_key, old_named = buttons.get(client.client_id, (None, None, ""))
            if old is not None and old_key == key:
                return
            folder = self._approve_folders.get(client.client_id)
            if folder is None:  # the client's own, so no other page ever holds its buttons
                order_f = (self.grasps_folder.order + self.tracking_folder.order) / 2
                folder = client.gui.add_folder("Approve", order=order_f)
                self._approve_folders[client.client_id] = folder
            with folder:
                button = client.gui.add_button(
                    label,
                    icon=viser.Icon.PLAYER_PLAY,
                    color="red",
                    disabled=key is None,
                    order=order,
                )
            button.on_click(lambda e, k=key, c=client.client_id: on_press(e, c, k))
            buttons[client.client_id] = (button, key, named)
            if old is not None:
                if old_key is not None:
                    self._retired_approvals[old._impl.uuid] = old_named
                    while len(self._retired_approvals) > 256:
                        self._retired_approvals.pop(next(iter(self._retired_approvals)))
                old.remove()

    def _refresh_approvals(self) -> None:
        prepared = self.engine.prepared
        for client in list(self.server.get_clients().values()):
            self._refresh_approval(client, prepared)
        self._refresh_chain()
        shown = self.ghosts.shown
        if shown is not None and (prepared is None or prepared.plan_hash != shown):
            self._clear_preview("the plan it showed is no longer the plan")

    def _clear_preview(self, why: str) -> None:
        if self.ghosts.clear():
            self._overlay_note(f"the motion preview was cleared: {why}")

    def _refresh_chain(self) -> None:
        """The chain panel and every client's Approve chain button, as the chain is now."""
        eng = self.engine
        with self._lock:  # one refresh at a time: the last one shows the chain as it is
            queue, planned = list(self._chain_queue), self._planned_queue
            running = self._chain_running()
            blocker = eng.chain_refusal()
            self.chain_md.content = _chain_text(queue, eng.chain, planned, blocker, running)
            for client in list(self.server.get_clients().values()):
                self._refresh_chain_button(client)

    def _chain_running(self) -> bool:
        st = self.engine.state()
        return st.busy == "execute_chain" or "execute_chain" in st.queued

    def _on_approve(self, event: Any, owner_id: int, plan_hash: str | None) -> None:
        client = getattr(event, "client", None)
        if event.client_id != owner_id:
            return  # only the client whose page drew the button can press it
        if plan_hash is None:
            self._tell(client, "Refused", "no plan to approve: pick a grasp", verb="execute")
            return
        with self._lock:  # before the submit: the motion's "started" may come back at once
            before, self._running_goal = self._running_goal, self._plan_goals.get(plan_hash)
        if not self._submit(event, "execute", plan_hash=plan_hash):
            with self._lock:
                self._running_goal = before

    def _on_approve_chain(self, event: Any, owner_id: int, key: tuple[str, int] | None) -> None:
        if event.client_id != owner_id:
            return  # only the client whose page drew the button can press it
        if key is None:
            self._tell(
                getattr(event, "client", None),
                "Refused",
                "no chain to approve: queue steps and plan the chain",
            )
            return
        self._submit(event, "execute_chain", chain_hash=key[0], from_step=key[1])

    # ------------------------------------------------------------------ the chain queue
    def _chain_step_of(self, name: str) -> tuple[str, dict, str]:
        """The queued step for choice ``name``, with the inputs as they are now; raises
        ValueError with the reason when it cannot be queued."""
        verb = CHAIN_STEPS.get(name)
        if verb is None:
            raise ValueError(f"chain step {name!r} is not one of {list(CHAIN_STEPS)}")
        if verb == "plan_grasp":
            choice = self.grasp_choice.value
            if choice.startswith("#"):
                k = int(choice[1:].split()[0])
                return verb, {"index": k}, f"pick grasp #{k}"
            g = self.engine.grasps
            if g is None or not g.grasps:
                raise ValueError("pick: no grasps proposed; query and propose grasps first")
            return verb, {"index": 0}, "pick the top grasp #0"
        if verb == "plan_place":
            x, y = (float(v) for v in self.place_xy.value)
            yaw = None if self.place_keep_yaw.value else float(self.place_yaw.value)
            turn = "its yaw kept" if yaw is None else f"yaw {yaw:g}°"
            return (
                verb,
                {"x_m": x, "y_m": y, "yaw_deg": yaw},
                f"place at ({x:.3f}, {y:.3f}) m, {turn}",
            )
        if verb == "plan_place_on":
            text = self.place_on_text.value.strip()
            if not text:
                raise ValueError("place on: type what to put it on (e.g. pan) in Place on")
            yaw = None if self.place_keep_yaw.value else float(self.place_yaw.value)
            return verb, {"text": text, "yaw_deg": yaw}, f"place on {text}"
        if verb == "plan_open_drawer":
            d = float(self.drawer_m.value)
            return verb, {"distance_m": d}, f"open drawer {d:.2f} m"
        return verb, {}, name.lower()

    def _on_chain_add(self, event: Any) -> None:
        if not self._operator_only(event, "add a chain step"):
            return
        try:
            step = self._chain_step_of(self.chain_step.value)
        except ValueError as e:
            self._tell(event.client, "Refused", str(e))
            return
        with self._lock:
            if len(self._chain_queue) >= MAX_CHAIN_STEPS:
                self._tell(event.client, "Refused", f"a chain has {MAX_CHAIN_STEPS} steps at most")
                return
            self._chain_queue.append(step)
        self._refresh_chain()

    def _on_chain_edit(self, event: Any, what: str) -> None:
        """Remove the last queued step ("undo") or all of them ("clear")."""
        if not self._operator_only(event, f"{what} the chain"):
            return
        with self._lock:
            if what == "clear":
                self._chain_queue.clear()
            elif self._chain_queue:
                self._chain_queue.pop()
        self._refresh_chain()

    def _on_chain_plan(self, event: Any) -> None:
        if not self._operator_only(event, "plan the chain"):
            return
        with self._lock:
            queue = list(self._chain_queue)
        if not queue:
            self._tell(event.client, "Refused", "plan the chain: no steps queued; add steps first")
            return
        with self._lock:  # set first: the planned chain's event may come back at once
            before, self._planned_queue = self._planned_queue, queue
        if not self._submit(event, "plan_chain", steps=[(v, dict(k)) for v, k, _ in queue]):
            with self._lock:
                self._planned_queue = before

    # ------------------------------------------------------------------ intents
    def _submit(self, event: Any, verb: str, **kwargs: Any) -> bool:
        """Queue ``verb`` for the operator; tell the clicking client why not when it cannot."""
        client = getattr(event, "client", None)
        if not self._operator_only(event, verb):
            return False
        try:
            self.engine.submit(verb, **kwargs)
        except (VerbRefusedError, ValueError) as e:
            self._tell(client, "Refused", str(e), verb=verb)
            return False
        return True

    def _operator_only(self, event: Any, verb: str) -> bool:
        """Whether the client behind ``event`` is the operator; tells it why not."""
        if self.is_operator(getattr(event, "client_id", None)):
            return True
        self._tell(
            getattr(event, "client", None),
            "Not allowed",
            f"{verb}: only the operator may do this; unlock operator controls with the passcode",
            verb=verb,
        )
        return False

    def _tell(self, client: Any, title: str, body: str, *, verb: str | None = None) -> None:
        """A refusal for the client that asked (the status line for the server's own);
        one naming ``verb`` goes in the history."""
        if verb is not None:
            what = "approval" if verb in ("execute", "execute_chain") else None
            self._record_refusal(getattr(client, "client_id", None), verb, body, what)
        if client is None:
            self.status.set(body)
            return
        self._notify(client, title, body)

    def _role(self, client_id: int | None) -> str:
        return "operator" if client_id is None or self.is_operator(client_id) else "viewer"

    def _record_refusal(
        self, client_id: int | None, verb: str, why: str, what: str | None = None
    ) -> None:
        """A refusal in the history, with the client's role; a client that is refused over
        and over gets a few lines a minute, the next one counting those left out."""
        if self.history is None:
            return
        allowed, left_out = self._refusal_budget.take(client_id)
        if not allowed:
            return
        extras = {"left_out": left_out} if left_out else {}
        self.history.record(
            verb,
            "refused",
            role=self._role(client_id),
            what=what,
            reason=reason_words(verb, why),
            **extras,
        )

    def _show_history(self) -> None:
        """The History panel: the log's last entries, newest first (shared, read-only)."""
        if self.history is None or self._closed:
            return
        with self._history_lock:
            log = self.history
            shown = log.recent(self.config.history_shown)
            self.history_md.content = history_md(shown, log.count, log.path.parent)

    def _on_export(self, event: Any) -> None:
        """Export run: the scene saved as ``scene`` in the run's folder, beside its log."""
        self._scene_file_verb(event, "save", lambda: self.history.path.parent / "scene")

    def _notify(self, client: Any, title: str, body: str, *, color: str = "red") -> None:
        """A note to one client (the shared status line is everyone's: not for refusals)."""
        client.add_notification(title, body, color=color, auto_close=6000)

    def _wire(self) -> None:
        self.scan_button.on_click(lambda e: self._submit(e, "scan"))
        self.build_button.on_click(lambda e: self._submit(e, "build"))
        self.cancel_button.on_click(self._on_cancel)
        self.save_button.on_click(self._on_save)
        self.load_button.on_click(self._on_load)
        self.query_button.on_click(self._on_query)
        self.proposals_button.on_click(lambda e: self._submit(e, "propose_objects"))
        self.propose_button.on_click(lambda e: self._submit(e, "propose_grasps"))
        self.grasp_choice.on_update(self._on_grasp_choice)
        self.stop_button.on_click(self._on_stop)  # open to everyone
        self.track_toggle.on_update(self._on_track_toggle)
        self.refine_button.on_click(lambda e: self._submit(e, "refine"))
        self.pca_view.on_update(lambda e: self._redraw_splats())
        self.show_splats.on_update(self._on_show_splats)
        self.object_threshold.on_update(lambda e: self._draw_histograms())
        self.part_threshold.on_update(lambda e: self._draw_histograms())
        self.show_all.on_update(lambda e: self._redraw_splats())
        self.show_frusta.on_update(self._on_show_frusta)
        self.place_button.on_click(self._on_place)
        self.place_on_button.on_click(self._on_place_on)
        self.put_back_button.on_click(lambda e: self._submit(e, "plan_put_back"))
        self.release_button.on_click(lambda e: self._submit(e, "plan_release"))
        self.home_button.on_click(lambda e: self._submit(e, "plan_home"))
        self.open_drawer_button.on_click(
            lambda e: self._submit(e, "plan_open_drawer", distance_m=float(self.drawer_m.value))
        )
        self.close_drawer_button.on_click(lambda e: self._submit(e, "plan_close_drawer"))
        self.chain_add_button.on_click(self._on_chain_add)
        self.chain_undo_button.on_click(lambda e: self._on_chain_edit(e, "undo"))
        self.chain_clear_button.on_click(lambda e: self._on_chain_edit(e, "clear"))
        self.chain_plan_button.on_click(self._on_chain_plan)
        self.server.scene.on_click(modifier="shift")(self._on_table_click)

    def _on_place(self, event: Any) -> None:
        x_m, y_m = (float(v) for v in self.place_xy.value)
        yaw = None if self.place_keep_yaw.value else float(self.place_yaw.value)
        self._submit(event, "plan_place", x_m=x_m, y_m=y_m, yaw_deg=yaw)

    def _on_place_on(self, event: Any) -> None:
        if not self._operator_only(event, "place on"):
            return
        try:
            verb, kwargs, _ = self._chain_step_of("Place on (the text)")
        except ValueError as e:
            self._tell(event.client, "Refused", str(e))
            return
        self._submit(event, verb, **kwargs)

    def _on_table_click(self, event: Any) -> None:
        """Shift+click on the table: the operator's place point (a viewer is told no)."""
        if not self._operator_only(event, "place point"):
            return
        table = self.engine.table
        hit = table_point(event.ray_origin, event.ray_direction, table.height_m if table else 0.0)
        if hit is None:
            self._tell(event.client, "Refused", "place point: the click does not hit the table")
            return
        self.place_xy.value = (round(hit[0], 4), round(hit[1], 4))
        self._notify(
            event.client, "Place", f"place point x {hit[0]:.3f} m, y {hit[1]:.3f} m", color="blue"
        )

    def _on_stop(self, event: Any) -> None:
        """Stop robot, open to every page; the pages are told whether a motion stopped."""
        moving = self.engine.state().executing
        self.engine.stop_robot()
        who = "the operator" if self.is_operator(event.client_id) else "a viewer"
        text = (
            f"Robot stopped by {who}: the running motion was aborted"
            if moving
            else f"Stop robot pressed by {who}: no motion was running; the robot stays still"
        )
        self.status.set(text)
        if self.history is not None:
            self.history.record(
                "stop_robot", "done", role=self._role(event.client_id), what="stop", reason=text
            )
        for c in self.server.get_clients().values():
            self._notify(c, "Stop robot", text, color="orange")

    def _on_cancel(self, event: Any) -> None:
        if self._operator_only(event, "cancel"):
            self.engine.cancel()

    def _scene_options(self) -> list[str]:
        return self.store.names() or ["(none saved)"]

    def _refresh_scene_list(self) -> None:
        options = self._scene_options()
        current = self.saved_scenes.value
        self.saved_scenes.options = options
        if current in options:
            self.saved_scenes.value = current

    def _on_save(self, event: Any) -> None:
        self._scene_file_verb(event, "save", lambda: self.store.path_for_save(self.save_name.value))

    def _on_load(self, event: Any) -> None:
        self._scene_file_verb(
            event, "load", lambda: self.store.path_for_load(self.saved_scenes.value)
        )

    def _scene_file_verb(self, event: Any, verb: str, path_of: Callable[[], Path]) -> None:
        """Save or load at the store's path for the chosen name (the operator's only)."""
        if not self._operator_only(event, verb):
            return
        try:
            path = path_of()
        except SceneNameError as e:
            self._tell(event.client, "Refused", str(e))
            return
        with self._lock:  # before the submit: the verb's "started" may come back at once
            before, self._saved_path = self._saved_path, str(path)
        if not self._submit(event, verb, path=str(path)):
            with self._lock:
                self._saved_path = before

    def _query_fields(self) -> QueryPress:
        return QueryPress(
            self.object_text.value,
            self.part_text.value,
            self.negatives_text.value,
            (float(self.object_threshold.value), float(self.part_threshold.value)),
            None if self.instance_number.value < 0 else int(self.instance_number.value),
        )

    def _query_inputs(self) -> tuple[Any, ...]:
        return (
            self.object_text,
            self.part_text,
            self.negatives_text,
            self.object_threshold,
            self.part_threshold,
            self.instance_number,
        )

    def _on_gui_message(self, client_id: int, uuid: str, handle: Any) -> None:
        """Every GUI message of a client, on the event loop in its order (QueryPress)."""
        with self._press_lock:
            if uuid == self.query_button._impl.uuid:
                self._query_presses[client_id] = self._query_at
                return
            label = self._retired_queries.get(uuid)
        client = self._client(client_id) if label is not None else None
        if client is not None and self.is_operator(client_id):
            self._send_query_fields(client, self._query_fields())
            self._notify(
                client,
                "Query not run",
                f"the words changed since your page drew {label!r}: the fields and the button "
                f"now show what the server has ({self.query_button.label!r}); check them and "
                "press it again",
            )

    def _on_gui_applied(self, client_id: int, handle: Any) -> None:
        """A query input changed: the Query button is made anew, naming the new words."""
        if not any(handle is h for h in self._query_inputs()):
            return
        with self._press_lock:
            now = self._query_fields()
            if now == self._query_at:
                return
            old = self.query_button
            self._query_at = now
            with self.query_folder:
                self.query_button = self.server.gui.add_button(
                    now.label(), icon=viser.Icon.SEARCH, disabled=old.disabled, order=old.order
                )
            self.query_button.on_click(self._on_query)
            self._retired_queries[old._impl.uuid] = old.label
            while len(self._retired_queries) > 256:
                self._retired_queries.pop(next(iter(self._retired_queries)))
            old.remove()

    def _send_query_fields(self, client: Any, press: QueryPress) -> None:
        """Show ``client`` the query's fields as ``press`` holds them."""
        instance = -1 if press.instance is None else press.instance
        values = (press.object, press.part, press.negatives, *press.thresholds, instance)
        for handle, value in zip(self._query_inputs(), values, strict=True):
            send_value(client, handle, value)

    def _on_query(self, event: Any) -> None:
        if not self._operator_only(event, "query"):
            return
        with self._press_lock:
            press = self._query_presses.pop(event.client_id, None) or self._query_at
        self._send_query_fields(event.client, press)  # the page shows the words that run
        negatives = tuple(w.strip() for w in press.negatives.split(",") if w.strip())
        with self._lock:  # before the submit: the query's "started" may come back at once
            before, self._query_ran = self._query_ran, press
        if not self._submit(
            event,
            "query",
            object=press.object,
            part=press.part,
            negatives=negatives,
            thresholds=press.thresholds,
            instance=press.instance,
        ):
            with self._lock:
                self._query_ran = before

    def _on_grasp_choice(self, event: Any) -> None:
        if event.client_id is None:
            return  # the server set it (a new list, or a click on a gripper, planned there)
        self._plan_choice(event, self.grasp_choice.value)

    def _plan_choice(self, event: Any, value: str) -> None:
        if not value.startswith("#"):
            return
        index = int(value[1:].split()[0])
        if self._submit(event, "plan_grasp", index=index):
            self._highlight_grasp(index)

    def _on_track_toggle(self, event: Any) -> None:
        if event.client_id is None:
            return  # the server turned it off when tracking stopped
        if self.track_toggle.value:
            if not self.engine.tracking and not self._submit(event, "track_start"):
                self.track_toggle.value = False
        elif self.engine.tracking:
            threading.Thread(target=self.engine.track_stop, daemon=True).start()

    def _on_move(self, event: Any) -> None:
        self._submit(event, "move_object", name=self.move_object.value)

    def _on_show_frusta(self, _event: Any) -> None:
        for h in self._frusta:
            h.visible = bool(self.show_frusta.value)

    def _on_show_splats(self, _event: Any) -> None:
        if self._splats is not None:
            self._splats.visible = bool(self.show_splats.value)
        if self._split is not None:
            self._split.splats.visible = bool(self.show_splats.value)

    # ------------------------------------------------------------------ engine events
    def _on_event(self, ev: Event) -> None:
        if self._closed:
            return
        kind = ev.kind
        if kind == "progress":
            d = ev.data
            self.status.set(ev.message, d["done"] / max(d["total"], 1), busy=True)
        elif kind in ("started", "finished", "failed", "cancelled"):
            self.status.set(
                self._status_words(kind, ev),
                1.0 if kind == "finished" else None,
                busy=kind == "started",
            )
            self._set_busy(kind == "started")
            if kind == "failed":
                for c in self.server.get_clients().values():
                    c.add_notification(
                        f"{verb_name(ev.verb)} failed",
                        reason_words(ev.verb, ev.message),
                        color="red",
                        auto_close=8000,
                    )
            if kind == "finished" and ev.verb == "save":
                self._refresh_scene_list()
            if kind != "started":
                self._refresh_approvals()  # a plan the verb dropped has no button
            elif ev.verb == "execute_chain":
                self._refresh_chain()  # running: nothing to approve until it ends
        elif kind == "scene":
            if ev.verb == "scan":
                self._draw_frusta()
            elif "preview" in ev.data:
                self._remove_split()
                self._clear_proposals("the scene is being rebuilt")
                self._draw_splats(ev.data["preview"])
            elif "settled" in ev.data and self._split is not None:
                # The put-down object's look at rest: the ride's end poses its node so.
                self._overlay_note(f"{ev.message}; its Gaussians are drawn there")
            else:
                self._clear_proposals(f"the scene changed ({verb_name(ev.verb)})")
                self._redraw_splats()
        elif kind == "selection":
            self._draw_selection(ev.data.get("result"), ev.verb)
        elif kind == "proposals":
            self._draw_proposals(ev.data.get("proposals") or [])
        elif kind == "grasps":
            self._draw_grasps(ev.data.get("result"), self._grasps_cleared_why())
        elif kind == "plan":
            p = ev.data["prepared"]
            what = f"grasp #{p.grasp_index}" if p.grasp_index >= 0 else _plan_kind(p)
            chain = self.engine.chain
            if chain is not None and getattr(chain.next_step, "plan_hash", None) == p.plan_hash:
                what = f"chain step {chain.done + 1}/{len(chain.steps)}: {what}"
            headline = self._plan_headline(p)
            if p.preview is not None:
                self.ghosts.show(p.preview, p.plan.T_world_base)
                seen = f"{preview_words(p.preview)}; scrub it or play it in Motion preview"
            else:
                self._clear_preview(p.preview_note)
                seen = p.preview_note
            self.plan_md.content = (
                f"**{headline}.** Check the steps, then approve plan `{p.plan_hash[:12]}` "
                f"({what}):\n\n{_steps_md(p)}\n\nMotion preview: {seen}"
            )
            self.status.set(f"{headline}: check it, then approve")
            self._refresh_approvals()
        elif kind == "chain":
            self._refresh_chain()
            chain = ev.data.get("chain")
            if (
                chain is not None
                and chain.failed is not None
                and ev.message.startswith("chain stopped")
            ):
                for c in self.server.get_clients().values():
                    self._notify(c, "chain stopped", ev.message)
        elif kind == "approved":
            self._clear_preview("the plan was approved: the robot runs it")
        elif kind == "executed":
            r = ev.data["result"]
            self.execution_md.content = (
                f"execution: **{'success' if r.ok else 'failed'}**"
                + (f" — {self._running_goal}" if self._running_goal else "")
                + (f" — lifted {r.lift_m:.3f} m, held {r.held_s:.1f} s" if r.lift_m else "")
                + (f" — {r.reason}" if r.reason else "")
                + f" ({r.seconds:.0f} s)"
            )
            self.plan_md.content = "plan: none (the scene changed)"
            self._refresh_approvals()
        elif kind == "hand":
            self.hand_md.content = _hand_text(ev.data.get("hand"))
        elif kind == "track":
            self._on_track(ev)
        elif kind == "ride":
            self._on_ride(ev)
        elif kind == "log" and "scene version" in ev.message:
            self._refresh_approvals()

    def _status_words(self, kind: str, ev: Event) -> str:
        """The shared status line for a verb's start or end, in the operator's words."""
        verb = ev.verb
        if kind == "failed":
            return f"{verb_name(verb)} failed: {reason_words(verb, ev.message)}"
        if kind == "cancelled":
            return f"{verb_name(verb)} cancelled"
        asked = self._query_ran
        words = (
            ""
            if asked is None
            else f" '{asked.object}'" + (f" / '{asked.part}'" if asked.part else "")
        )
        if kind == "started":
            if verb == "query":
                return f"Querying{words}…"
            if verb in ("save", "load") and self._saved_path:
                return f"{verb_running(verb)} ({self._saved_path})…"
            if verb == "execute" and self._running_goal:
                return f"Moving the robot: {self._running_goal}…"
            return f"{verb_running(verb)}…"
        return self._finished_words(verb, words) or self.engine.state().status

    def _finished_words(self, verb: str | None, asked: str) -> str | None:
        """What a finished verb did, read from the engine's state (None: its own line)."""
        eng = self.engine
        if verb == "query":
            qr = eng.query_result
            if qr is None:
                return None
            if qr.reason:
                return f"Query{asked}: {qr.reason}"
            s = qr.summary()
            part = (
                f", {s['part_count']:,} of its {s['part']}" if s["part_count"] is not None else ""
            )
            return f"Selected {s['object_count']:,} Gaussians of '{s['object']}'{part}"
        if verb == "propose_objects":
            n = len(getattr(eng, "proposals", None) or [])
            if not n:
                return "No object proposals: nothing stands out of the table"
            return f"{n} object proposals: click one in the 3-D view"
        if verb == "select_proposal":
            qr = eng.query_result
            return None if qr is None else f"Selected {_proposal_name(qr)}"
        if verb == "propose_grasps":
            g = eng.grasps
            if g is None:
                return None
            if not g.grasps:
                return f"No grasp: {g.reason}"
            shown = min(len(g.grasps), self.config.max_grasps_drawn)
            return f"{count_words(shown, len(g.grasps), 'grasps')} drawn: pick one"
        if verb in ("save", "load") and self._saved_path:
            return f"{'Saved the scene to' if verb == 'save' else 'Loaded'} {self._saved_path}"
        if verb == "refine":
            return "Re-optimised the changed region; the selection was cleared: query again"
        if verb == "track_start":
            qr = eng.query_result
            return f"Tracking '{qr.object_text}'" if qr is not None else "Tracking"
        if verb == "execute":
            r = eng.last_execution
            if r is None:
                return None
            goal = self._running_goal or f"the {r.kind} plan"
            if not r.ok:
                return f"The motion failed ({goal}): {r.reason}"
            held = f": lifted {r.lift_m:.3f} m, held {r.held_s:.1f} s" if r.lift_m else ""
            return f"Done: {goal}{held}"
        if verb is not None and verb.startswith("plan_") and eng.prepared is not None:
            return f"{self._plan_headline(eng.prepared)}: check it, then approve"
        if verb == "move_object":
            return "Moved the object (as a person would)"
        return None

    def _plan_headline(self, prepared: Any) -> str:
        """ "Plan ready: pick the mug by its handle, 7 steps, about 25 s" (remembered by
        hash: the motion's line names what was approved)."""
        plan = prepared.plan
        if plan is None:
            return f"Plan ready: {prepared.description}"
        robot = self.engine.source.robot
        T0 = q0 = None
        try:
            if robot is not None:
                st = robot.state()
                T0, q0 = st.T_base_ee, st.q
        except Exception:  # a robot that cannot say: the estimate starts at step 1
            T0 = q0 = None
        factor = getattr(getattr(robot, "config", None), "relative_dynamics_factor", 0.15)
        seconds = plan_duration_s(plan, T_base_ee_start=T0, q_start=q0, dynamics_factor=factor)
        with self._lock:
            self._plan_goals[prepared.plan_hash] = plan_goal(plan)
            while len(self._plan_goals) > 64:
                self._plan_goals.pop(next(iter(self._plan_goals)))
        return plan_headline(plan, seconds)

    def _grasps_cleared_why(self) -> str:
        """Why the engine cleared the grasps now, from what it is doing."""
        busy = self.engine.state().busy or ""
        if busy in ("execute", "execute_chain"):
            return "the object moved; propose grasps again"
        if busy in ("query", "select_proposal"):
            return "a new selection"
        if busy in ("refine", "load", "build"):
            return "the scene changed; query and propose grasps again"
        return "the scene changed" if self.engine.tracking or busy else ""

    def _set_busy(self, busy: bool) -> None:
        for b in (self.scan_button, self.build_button, self.propose_button):
            b.disabled = busy
        with self._press_lock:  # the Query button is swapped on the event loop
            self.query_button.disabled = busy

    # ------------------------------------------------------------------ drawing
    def _draw_frusta(self) -> None:
        for h in self._frusta:
            h.remove()
        self._frusta = add_camera_frusta(self.server, self.engine.frames, thumbnail_width=96)
        for h in self._frusta:  # they cover the table: shown on request
            h.visible = bool(self.show_frusta.value)

    def _colors(self, scene: Any) -> np.ndarray | None:
        if not self.pca_view.value or scene.decoder is None:
            return None
        from app.feature_colors import decode_features, pca_colors

        return pca_colors(decode_features(scene, "object")).numpy()

    def _view_mask(self, scene: Any) -> np.ndarray | None:  # [N] bool, None: all shown
        """The Gaussians inside the arm's workspace box grown by ``view_margin_m`` (None
        when "Show everything" is ticked, or with no robot to have a workspace)."""
        if self.show_all.value or self.engine.source.robot is None:
            return None
        from robot_io.reach import WorkspaceBox

        box, m = WorkspaceBox(), self.config.view_margin_m
        T_base_world = np.linalg.inv(np.asarray(self.engine.source.T_world_base, np.float64))
        p = scene.means.detach().cpu().numpy().astype(np.float64)
        p = p @ T_base_world[:3, :3].T + T_base_world[:3, 3]
        lo, hi = np.asarray(box.min_m) - m, np.asarray(box.max_m) + m
        return np.all((p >= lo) & (p <= hi), axis=1)

    def _draw_splats(self, scene: Any, *, mask: np.ndarray | None = None) -> None:
        shown = self._view_mask(scene)
        if shown is not None:
            mask = shown if mask is None else np.asarray(mask, bool) & shown
        a = splat_arrays(
            scene, mask=mask, colors=self._colors(scene), min_opacity=self.config.splat_opacity_min
        )
        with self._lock:
            if self._splats is not None:
                self._splats.remove()
            self._splats = self.server.scene.add_gaussian_splats(
                "/world/splats",
                centers=a["centers"],
                covariances=a["covariances"],
                rgbs=a["rgbs"],
                opacities=a["opacities"],
                visible=bool(self.show_splats.value),
            )
            self._splat_index = a["index"]

    def _redraw_splats(self) -> None:
        """Every Gaussian as the scene holds them now. A split-off object that nothing moves
        any more is merged back here (its node goes: nothing is drawn twice); one that
        still moves keeps its node, and the rest are drawn without it."""
        with self.engine.scene_lock:
            scene = self.engine.scene
            if scene is None:
                return
            split = self._split
            if split is not None and (not split.active or len(split.mask) != len(scene)):
                self._remove_split()
                split = None
            self._draw_splats(scene, mask=None if split is None else ~split.mask)
        self._draw_selection_nodes()

    def _draw_histograms(self) -> None:
        """Each threshold slider's histogram of the last query's scores, at the slider's
        value now (light: 100 bars, redrawn as the slider moves)."""
        from app.score_histogram import histogram_svg

        result = self._selection
        for sel, slider, html in (
            (getattr(result, "object", None), self.object_threshold, self.object_histogram),
            (getattr(result, "part", None), self.part_threshold, self.part_histogram),
        ):
            counts = None if sel is None else sel.info.get("histogram")
            html.content = "" if counts is None else histogram_svg(counts, float(slider.value))

    def _draw_selection(self, result: Any, verb: str | None = None) -> None:
        """The selection's line, and its highlight (:meth:`_draw_selection_nodes`)."""
        self._selection = result
        self._draw_histograms()
        self._clear_proposals("a new selection" if result is not None else "the scene changed")
        if result is None:
            why = {
                "refine": "Re-optimise changed the scene: query again",
                "load": "a scene was loaded: query again",
                "build": "the scene was rebuilt: query again",
            }.get(self.engine.state().busy or "", "")
            self.selection_md.content = "selection: none" + (f" ({why})" if why else "")
            if why:
                self._overlay_note(f"the selection highlight was cleared: {why}")
        else:
            s = result.summary()
            if verb == "select_proposal":
                text = f"selection: **{_proposal_name(result)}**"
            else:
                text = f"selection: **{s['object_count']}** Gaussians of '{s['object']}'"
                if s["part_count"] is not None:
                    text += f", **{s['part_count']}** of part '{s['part']}'"
            if result.reason:
                text += f" — {result.reason}"
            ran, now = self._query_ran, self._query_fields()
            if (
                verb == "query"
                and ran is not None
                and (ran.object, ran.part) != (now.object, now.part)
            ):
                text += (
                    f" (the fields changed since Query was pressed: now '{now.object}' / "
                    f"'{now.part}'; press Query to run them)"
                )
            self.selection_md.content = text + _instances_text(result)
        self._draw_selection_nodes()

    def _draw_selection_nodes(self) -> None:
        """The selection's highlight where its Gaussians are now: the part of it that an
        object's own node moves (tracked, riding, or put down since) is drawn in that node,
        so it follows the object instead of staying behind as a ghost."""
        for h in self._selection_nodes:
            h.remove()
        self._selection_nodes = []
        result, scene, split = self._selection, self.engine.scene, self._split
        if result is None or scene is None:
            return
        with self.engine.scene_lock:
            means = scene.means.detach().cpu().numpy()
        inside = None
        if split is not None and len(split.mask) == len(means):
            inside = split.mask
            back = np.linalg.inv(split.T)  # world now -> the node's frame
        for name, sel, tint, size in (
            ("object", result.object, OBJECT_TINT, 0.006),
            ("part", result.part, PART_TINT, 0.008),
        ):
            if sel is None or sel.empty:
                continue
            idx = sel.indices.cpu().numpy()
            groups = [("/world/selection", idx, None)]
            if inside is not None:
                groups = [
                    ("/world/selection", idx[~inside[idx]], None),
                    (f"{split.root}/selection", idx[inside[idx]], back),
                ]
            for root, ids, T in groups:
                if len(ids) == 0:
                    continue
                p = means[ids] if T is None else means[ids] @ T[:3, :3].T + T[:3, 3]
                colors = np.tile((255 * tint).astype(np.uint8), (len(ids), 1))
                self._selection_nodes.append(
                    self.server.scene.add_point_cloud(
                        f"{root}/{name}", p, colors, point_size=size, point_shading="flat"
                    )
                )
        self._draw_instance_nodes(result, means)

    def _draw_instance_nodes(self, result: Any, means: np.ndarray) -> None:
        """Several instances of the object: each drawn in its own colour with its number, so
        the operator can pick one with "Instance" (listed by :func:`_instances_text`)."""
        instances = result.object.instances
        if len(instances) < 2:
            return
        for k, inst in enumerate(instances):
            idx = inst.indices.cpu().numpy()
            rgb = (255 * np.array(colorsys.hsv_to_rgb(k / len(instances), 0.8, 1.0))).astype(
                np.uint8
            )
            name = f"/world/selection/instance_{k}"
            self._selection_nodes += [
                self.server.scene.add_point_cloud(
                    name, means[idx], np.tile(rgb, (len(idx), 1)), point_size=0.006
                ),
                self.server.scene.add_label(
                    f"{name}_label", f"instance {k}", position=inst.centroid_m
                ),
            ]

    def _overlay_note(self, text: str) -> None:
        """The page's line on what the 3-D view dropped or moved, and why."""
        self.overlay_md.content = f"view: {text}"

    def _clear_proposals(self, why: str) -> None:
        """The proposal boxes go (a new selection, a changed scene); the page says why."""
        if self._proposal_nodes:
            n = len(self._proposal_nodes)
            self._overlay_note(f"the {n} object proposal boxes were cleared: {why}")
        for h in self._proposal_nodes:
            h.remove()
        self._proposal_nodes = []

    def _draw_proposals(self, proposals: list) -> None:
        for h in self._proposal_nodes:
            h.remove()
        self._proposal_nodes = []
        scene = self.engine.scene
        if scene is None:
            return
        means = scene.means.detach().cpu().numpy()
        for k, sel in enumerate(proposals):
            p = means[sel.indices.cpu().numpy()]
            lo, hi = p.min(0), p.max(0)
            box = self.server.scene.add_box(
                f"/world/proposals/{k}",
                color=(60, 200, 255),
                dimensions=tuple(np.maximum(hi - lo, 0.01)),
                position=tuple((lo + hi) / 2),
                opacity=0.25,
            )
            box.on_click(lambda e, k=k: self._submit(e, "select_proposal", index=k))
            self._proposal_nodes.append(box)
        self.selection_md.content = (
            f"{len(proposals)} object proposals: click one in the 3-D view"
            if proposals
            else "no object proposals: nothing stands out of the table"
        )

    def _draw_grasps(self, result: Any, why: str = "") -> None:
        if self._grasp_nodes and result is None:
            n = len(self._grasp_nodes)
            self._overlay_note(f"the {n} grippers drawn were cleared" + (f": {why}" if why else ""))
        for h in (*self._grasp_nodes, *self._grasp_labels):
            h.remove()
        self._grasp_nodes, self._grasp_labels = [], []
        self.card_md.content = ""
        self.plan_md.content = "plan: none"
        if result is None or not result.grasps:
            self.grasp_choice.options = ["(none)"]
            self.grasp_choice.value = "(none)"
            if result is not None:
                self.plan_md.content = f"no grasp: {result.reason}"
            return
        gripper = self.engine.config.grasp.gripper
        options = ["(none)"]
        for k, g in enumerate(result.grasps[: self.config.max_grasps_drawn]):
            v, f = gripper_mesh(g.T_world_grasp, g.width_m + 0.01, gripper)
            node = self.server.scene.add_mesh_simple(
                f"/world/grasps/{k}",
                v,
                f,
                color=score_color(g.score),
                opacity=0.9 if k == 0 else 0.35,  # the best solid, the rest faint
                cast_shadow=False,
                receive_shadow=False,
            )
            node.on_click(lambda e, k=k: self._pick_grasp(e, k))
            self._grasp_nodes.append(node)
            # The rank, above the hand (its -z, away from the fingers' approach).
            above = g.T_world_grasp[:3, 3] - 0.12 * g.T_world_grasp[:3, 2]
            self._grasp_labels.append(
                self.server.scene.add_label(f"/world/grasp_ranks/{k}", f"#{k}", position=above)
            )
            options.append(f"#{k} score {g.score:.2f} width {1000 * g.width_m:.0f} mm")
        self.grasp_choice.options = options
        self.grasp_choice.value = "(none)"
        shown = len(options) - 1
        self.plan_md.content = (
            f"{count_words(shown, len(result.grasps), 'grasps')} drawn: pick one (in the list, "
            "or click a gripper)"
        )

    def _pick_grasp(self, event: Any, k: int) -> None:
        """A click on gripper ``k`` chooses it, with the clicking client's authority."""
        options = self.grasp_choice.options
        if k + 1 >= len(options):
            return
        if self.is_operator(getattr(event, "client_id", None)):
            self.grasp_choice.value = options[k + 1]  # shown; its callback ignores the server
        self._plan_choice(event, options[k + 1])

    def _highlight_grasp(self, k: int) -> None:
        from app.grasp_card import grasp_card_md

        g = self.engine.grasps
        if g is not None and 0 <= k < len(g.grasps):
            self.card_md.content = grasp_card_md(g.grasps[k], k)
        for i, node in enumerate(self._grasp_nodes):
            node.opacity = 0.95 if i == k else 0.2
            if i == k:
                node.color = CHOSEN_GRASP_COLOR
            elif g is not None and i < len(g.grasps):
                node.color = score_color(g.grasps[i].score)

    def _on_track(self, ev: Event) -> None:
        info = ev.data.get("info") or {}
        status = info.get("status", ev.message)
        self.track_md.content = (
            f"tracking **{info.get('object', '?')}**: {status}"
            + (f" ({info.get('reason')})" if info.get("reason") else "")
            + f" · inliers {info.get('inliers', 0)} · {info.get('rate_hz', 0):.1f} Hz"
            + f" · lost steps {info.get('lost_steps', 0)}"
            + _settle_text(info.get("settle"))
        )
        T = np.asarray(info.get("T_total", np.eye(4)), dtype=np.float64)
        if status in ("stopped", "error"):
            self.track_toggle.value = False
            self._end_split(T)
            if self._grasp_nodes and self.engine.grasps is None:
                self._draw_grasps(None, "the tracked object moved; propose grasps again")
            return
        if ev.verb == "track_start":
            self._start_split()
            return
        now = time.monotonic()
        if now - self._last_track_draw >= 1.0 / self.config.track_draw_hz:
            self._last_track_draw = now
            self._move_split(T)

    def _on_ride(self, ev: Event) -> None:
        """Gaussians riding with the hand: split off at the start (the event carries their
        mask), moved by the hand's motion since; at the end (posed by the motion the engine
        applied in all) they stay in their node until the next full redraw."""
        d = ev.data
        if d.get("mask") is not None:
            self._start_split(d["mask"], d.get("object") or "held")
        elif d.get("object") is None:
            self._end_split(None if d.get("T") is None else np.asarray(d["T"]))
        elif d.get("T") is not None:
            self._move_split(np.asarray(d["T"]))

    def _move_split(self, T: np.ndarray) -> None:  # [4, 4] motion since this ride/track began
        import viser.transforms as vtf

        split = self._split
        if split is None:
            return
        split.T = np.asarray(T, dtype=np.float64) @ split.base
        split.frame.wxyz = vtf.SO3.from_matrix(split.T[:3, :3]).wxyz
        split.frame.position = split.T[:3, 3]

    def _start_split(self, mask: Any = None, name: str | None = None) -> None:
        """Split a moving object off into its own node (the tracked one, or ``mask`` [N]
        bool); tracking or the hand then only moves the node. An object whose node is still
        there (it rode or was tracked before, and no full redraw came since) moves on from
        where it is, with nothing sent again."""
        eng = self.engine
        qr = eng.query_result
        if eng.scene is None or (mask is None and qr is None):
            return
        with eng.scene_lock:
            if mask is None:
                mask, name = qr.object.mask(len(eng.scene)), qr.object_text
            mask = np.asarray(mask.cpu() if hasattr(mask, "cpu") else mask, dtype=bool)
            if len(mask) != len(eng.scene):
                return
            split = self._split
            if split is not None and np.array_equal(split.mask, mask):
                split.base, split.active = split.T.copy(), True
                return
            self._remove_split()
            self._draw_splats(eng.scene, mask=~mask)
            a = splat_arrays(
                eng.scene,
                mask=mask,
                colors=self._colors(eng.scene),
                min_opacity=self.config.splat_opacity_min,
            )
        root = f"/world/objects/{_node_name(name or 'object')}"
        frame = self.server.scene.add_frame(root, show_axes=False)
        splats = self.server.scene.add_gaussian_splats(
            f"{root}/splats",
            centers=a["centers"],
            covariances=a["covariances"],
            rgbs=a["rgbs"],
            opacities=a["opacities"],
            visible=bool(self.show_splats.value),
        )
        self._split = _Split(mask, root, frame, splats)
        self._draw_selection_nodes()  # the highlight moves with it

    def _end_split(self, T: np.ndarray | None) -> None:
        """Nothing moves the split-off object any more: its node stays, posed by ``T`` (the
        motion since this ride or track began, as applied to the scene; None: as it is)."""
        if self._split is None:
            return
        if T is not None:
            self._move_split(T)
        self._split.active = False

    def _remove_split(self) -> None:
        split, self._split = self._split, None
        if split is not None:
            for h in self._selection_nodes:  # some are the node's children
                h.remove()
            self._selection_nodes = []
            split.splats.remove()
            split.frame.remove()

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self._closed = True
        self.ghosts.close()
        if self.joints is not None:
            self.joints.stop()


def _instances_text(result: Any) -> str:
    """The selection's list of instances, when the object matched several."""
    instances = result.object.instances
    if len(instances) < 2:
        return ""
    lines = []
    for k, inst in enumerate(instances):
        c = ", ".join(f"{v:.3f}" for v in inst.centroid_m)
        lines.append(
            f"- instance {k}: {len(inst)} Gaussians at ({c}), similarity {inst.similarity:.2f}"
        )
    return "\n\n" + "\n".join(lines)


def _node_name(text: str) -> str:
    out = "".join(c if c.isalnum() else "_" for c in text.strip().lower())
    return out or "object"


OnEvent = Callable[[Event], None]


def _settle_text(settle: dict | None) -> str:
    """The track line's note on the last search over turns (``YawSearch.summary``)."""
    if not settle:
        return ""
    if settle.get("accepted"):
        return f" · turn found at rest: {settle.get('turn_deg', 0):+.0f}°"
    return ""
