"""Each page's ghost FR3, posed along the plan shown before it is approved.

The plan's :class:`app.motion_preview.MotionPreview` is drawn on every client as a
translucent FR3 of its own (the collision hulls of franky-sim's ``fr3.urdf``, the URDF the
live robot is drawn from) under ``/world/preview``, with a red mark at the hand of each
flagged step, and the client's own "Motion preview" folder: a scrub slider over the steps,
a Play button and the steps, the flagged ones marked and named. Each client scrubs its own
preview, viewers too: it changes nothing the operator approves, and the ghost never moves
the robot.

GUI callbacks only record what their client asked for; one thread of this module builds
the ghosts (a few kB of hulls per client) and poses them, so the URDF they share is only
ever posed there.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from app.motion_preview import MotionPreview, preview_md

log = logging.getLogger(__name__)

ROOT = "/world/preview"


@dataclass(frozen=True)
class GhostConfig:
    """How the ghost is drawn and played."""

    color_rgba: tuple[float, float, float, float] = (0.35, 0.65, 1.0, 0.35)  # translucent blue
    flag_rgb: tuple[int, int, int] = (230, 40, 40)  # the marks at flagged steps
    flag_radius_m: float = 0.012
    play_hz: float = 15.0  # path samples shown per second while playing (1 cm or 0.05 rad each)


@dataclass
class _Page:
    """One client's preview: its ghost, its marks and its folder."""

    client: Any  # viser.ClientHandle
    preview: MotionPreview
    ghost: Any = None  # app.viewer.RobotHandle
    nodes: list = field(default_factory=list)  # flag marks and the folder
    slider: Any = None
    step_md: Any = None
    sample: int = -1  # the path sample the ghost shows
    playing: bool = False

    def remove(self) -> None:
        # The ghost's base frame is its URDF's root: removing it removes every link.
        for h in [*self.nodes, *(() if self.ghost is None else (self.ghost.base,))]:
            try:
                h.remove()
            except Exception:  # a client gone: nothing left to remove
                log.debug("preview node of a gone client", exc_info=True)


class PlanGhosts:
    """The motion preview on every client's page (see the module docstring)."""

    def __init__(
        self, server: viser.ViserServer, *, order: float, config: GhostConfig = GhostConfig()
    ):
        self.server, self.order, self.config = server, order, config
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._want: tuple[MotionPreview, np.ndarray] | None = None  # (preview, T_world_base)
        self._version = 0  # bumped by show() and clear()
        self._joined: set[int] = set()  # clients to draw for
        self._left: set[int] = set()
        self._asks: dict[int, tuple[str, int]] = {}  # client id -> ("seek", pose) | ("play", 0)
        self._pages: dict[int, _Page] = {}  # the thread's own
        self._urdf = None
        self._closed = False
        self.shown: str | None = None  # the hash of the plan the pages show (None: none)
        self._thread = threading.Thread(target=self._run, name="plan-ghosts", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ intent
    def show(self, preview: MotionPreview, T_world_base: np.ndarray) -> None:
        with self._lock:
            self._want = (preview, np.asarray(T_world_base, dtype=np.float64))
            self._version += 1
            self.shown = preview.plan_hash
        self._wake.set()

    def clear(self) -> bool:
        """No preview from now on; True when one was shown."""
        with self._lock:
            was = self._want is not None
            self._want, self.shown = None, None
            self._version += 1
        self._wake.set()
        return was

    def client_joined(self, client_id: int) -> None:
        with self._lock:
            self._joined.add(client_id)
        self._wake.set()

    def client_left(self, client_id: int) -> None:
        with self._lock:
            self._left.add(client_id)
            self._asks.pop(client_id, None)
        self._wake.set()

    def _ask(self, client_id: int | None, what: str, value: int = 0) -> None:
        if client_id is None:  # the server set the slider (while playing): no one asked
            return
        with self._lock:
            self._asks[client_id] = (what, value)
        self._wake.set()

    def close(self) -> None:
        self._closed = True
        self._wake.set()

    # ------------------------------------------------------------------ the thread
    def _run(self) -> None:
        version = 0
        while not self._closed:
            playing = any(p.playing for p in self._pages.values())
            self._wake.wait(1.0 / self.config.play_hz if playing else None)
            self._wake.clear()
            with self._lock:
                want, now = self._want, self._version
                joined, self._joined = self._joined, set()
                left, self._left = self._left, set()
                asks, self._asks = self._asks, {}
            try:
                for cid in left:
                    page = self._pages.pop(cid, None)
                    if page is not None:
                        page.remove()
                if now != version:  # a new plan, or none: every page is drawn again
                    version = now
                    for page in self._pages.values():
                        page.remove()
                    self._pages = {}
                    joined = set(self.server.get_clients())
                if want is not None:
                    clients = self.server.get_clients()
                    for cid in joined - set(self._pages) - left:
                        if cid in clients:
                            self._pages[cid] = self._draw(clients[cid], *want)
                for cid, (what, value) in asks.items():
                    page = self._pages.get(cid)
                    if page is not None:
                        self._answer(page, what, value)
                for page in self._pages.values():
                    if page.playing:
                        self._step(page)
            except Exception:  # a page that cannot be drawn must not stop the others
                log.exception("motion preview: drawing failed")

    def _draw(self, client: Any, preview: MotionPreview, T_world_base: np.ndarray) -> _Page:
        from app.viewer import add_robot, load_fr3_urdf

        if self._urdf is None:  # hulls: a few kB to each client, light for software WebGL
            self._urdf = load_fr3_urdf(hulls=True)
        cfg = self.config
        page = _Page(client, preview)
        page.ghost = add_robot(
            client,
            name=f"{ROOT}/robot",
            T_world_base=T_world_base,
            urdf=self._urdf,
            hulls=True,
            color=cfg.color_rgba,
        )
        for k, p in enumerate(preview.poses):
            if p.flagged:
                at = p.T_world_ee[:3, 3]
                page.nodes.append(
                    client.scene.add_icosphere(
                        f"{ROOT}/flag_{k}", cfg.flag_radius_m, color=cfg.flag_rgb, position=at
                    )
                )
                page.nodes.append(
                    client.scene.add_label(
                        f"{ROOT}/flag_{k}_label", p.describe(preview.margin_m), position=at
                    )
                )
        n = len(preview.poses) - 1
        folder = client.gui.add_folder("Motion preview", order=self.order)
        page.nodes.append(folder)
        with folder:
            page.slider = client.gui.add_slider(
                "Preview step", 0, n, 1, n, hint="the arm after each step (0: where it is now)"
            )
            play = client.gui.add_button("Play the plan", icon=viser.Icon.PLAYER_PLAY)
            page.step_md = client.gui.add_markdown("")
            client.gui.add_markdown(
                f"Steps (the ghost never moves the robot):\n\n{preview_md(preview)}"
            )
        cid = client.client_id
        page.slider.on_update(lambda e: self._ask(e.client_id, "seek", int(e.target.value)))
        play.on_click(lambda e: self._ask(e.client_id, "play"))
        self._pose(page, preview.sample_of_pose(n))
        log.debug("motion preview of plan %s drawn for client %s", preview.plan_hash[:12], cid)
        return page

    def _answer(self, page: _Page, what: str, value: int) -> None:
        pv = page.preview
        if what == "seek":
            page.playing = False
            self._pose(page, pv.sample_of_pose(int(np.clip(value, 0, len(pv.poses) - 1))))
        elif what == "play":
            page.playing = not page.playing
            if page.playing and page.sample >= len(pv.q_path) - 1:
                self._pose(page, 0)  # from the start again

    def _step(self, page: _Page) -> None:
        nxt = page.sample + 1
        if nxt >= len(page.preview.q_path):
            page.playing = False
            return
        self._pose(page, nxt)
        page.slider.value = int(page.preview.pose_of_sample[nxt])  # its callback ignores it

    def _pose(self, page: _Page, sample: int) -> None:
        pv = page.preview
        page.sample = sample
        finger_m = pv.width_path_m[sample] / 2  # each finger moves half the opening
        page.ghost.update(np.append(pv.q_path[sample], finger_m))
        k = int(pv.pose_of_sample[sample])
        p = pv.poses[k]
        mark = "🔴 " if p.flagged else ""
        x, y, z = p.T_world_ee[:3, 3]
        page.step_md.content = (
            f"step {k}/{len(pv.poses) - 1}: {mark}**{p.describe(pv.margin_m)}** · hand "
            f"{p.hand()}, at x {x:+.3f}, y {y:+.3f}, z {z:+.3f} m"
        )
