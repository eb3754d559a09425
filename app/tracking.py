"""One tracking session: an object's tracker, what it has done so far, and the last look
when it stops.

The engine's tracking thread, ``graspsplats track`` and ``graspsplats bench track`` all drive
a :class:`TrackingSession`: each supplies the frames and the timing (the engine reads its
live cameras at a rate, the command and the bench step the simulator), the session runs the
step, keeps the :class:`TrackInfo`, settles at the stop and re-optimises after the move.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from robot_io.frame import Frame
from track.config import TrackConfig
from track.object_tracker import ObjectTracker, TrackStep
from track.settle import YawSearch


@dataclass
class TrackInfo:
    """What tracking one object has done so far; the engine's ``track`` events carry it as
    :meth:`as_dict` (the UI and the dynamic bench read those keys)."""

    object: str  # what is tracked (the query's text, or a description of the selection)
    cameras: list[str]  # the tracking cameras (of those given, the ones that see it best)
    # Points sampled per camera at the start; after a step, that step's correspondences.
    points: dict[str, int] | int
    steps: int = 0  # tracking steps run
    lost_steps: int = 0  # steps that applied nothing (ObjectTracker.lost_steps)
    status: str = "started"  # started, then the last step's (ok, lost, stale); stopped, error
    rate_hz: float = 0.0  # smoothed rate of the steps [Hz]
    inliers: int = 0  # the last step's inliers
    # [4,4] motion of the object since the start (world -> world), rounded to 1e-6.
    T_total: np.ndarray = field(default_factory=lambda: np.eye(4))
    searches: int = 0  # searches over turns about the vertical (ObjectTracker.settle)
    turns_applied: int = 0  # ... that turned the object
    missed_frames: int = 0  # reads of the cameras that brought no frame (pose held meanwhile)
    reason: str | None = None  # the last step's reason, or the error's (None before either)
    settle: dict[str, Any] | None = None  # the last search's YawSearch.summary()

    def as_dict(self) -> dict[str, Any]:
        """The event payload: plain JSON values; ``reason`` and ``settle`` once set."""
        out: dict[str, Any] = {
            "object": self.object,
            "cameras": list(self.cameras),
            "points": dict(self.points) if isinstance(self.points, dict) else self.points,
            "steps": self.steps,
            "lost_steps": self.lost_steps,
            "status": self.status,
            "rate_hz": self.rate_hz,
            "inliers": self.inliers,
            "T_total": self.T_total.tolist(),
            "searches": self.searches,
            "turns_applied": self.turns_applied,
            "missed_frames": self.missed_frames,
        }
        if self.reason is not None:
            out["reason"] = self.reason
        if self.settle is not None:
            out["settle"] = dict(self.settle)
        return out

    def record_search(self, found: YawSearch) -> None:
        """Count one search over turns and keep its summary."""
        self.settle = found.summary()
        self.searches += 1
        self.turns_applied += int(found.accepted)


class TrackingSession:
    """Tracks the Gaussians ``mask`` of ``scene`` (:class:`track.object_tracker.ObjectTracker`)
    and keeps its :class:`TrackInfo`. ``lock`` (the engine's scene lock) is held while the
    tracker reads or moves the Gaussians."""

    def __init__(
        self,
        scene: Any,  # splat.scene.GaussianScene
        mask: torch.Tensor,  # [N] bool: the object's Gaussians
        config: TrackConfig = TrackConfig(),
        *,
        name: str = "",
        lock: contextlib.AbstractContextManager | None = None,
    ):
        self._lock = lock if lock is not None else contextlib.nullcontext()
        with self._lock:
            self.tracker = ObjectTracker(scene, mask, config)
        self.mask = mask
        self.config = config
        self.info = TrackInfo(object=name, cameras=[], points={})
        self.moved = False  # a step or the stop's search moved the object
        self.last_moved = False  # ... the last step did
        self._t_prev = time.perf_counter()

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras each step needs a frame from (those ``start`` kept)."""
        return self.tracker.camera_names

    def start(self, frames: Sequence[Frame]) -> dict[str, int]:
        """Sample the object's points in ``frames`` (one per camera); the points per kept
        camera."""
        with self._lock:
            points = self.tracker.start(frames)
        self.info = TrackInfo(
            object=self.info.object, cameras=list(self.tracker.camera_names), points=points
        )
        self._t_prev = time.perf_counter()
        return points

    def step(self, frames: Sequence[Frame]) -> TrackStep:
        """Track into ``frames`` (one per kept camera), move the Gaussians and update the info."""
        with self._lock:
            st = self.tracker.step(frames)
        now = time.perf_counter()
        rate = 1.0 / max(now - self._t_prev, 1e-6)
        self._t_prev = now
        info = self.info
        info.rate_hz = round(0.8 * info.rate_hz + 0.2 * rate if info.steps else rate, 2)
        info.steps += 1
        info.status, info.reason = st.status, st.reason
        info.inliers, info.points = st.inliers, st.points
        info.T_total = np.round(st.T_total, 6)
        info.lost_steps = self.tracker.lost_steps
        if st.settle is not None:
            info.record_search(st.settle)
        self.last_moved = st.status == "ok" and not np.allclose(st.T_step, np.eye(4), atol=1e-4)
        self.moved |= self.last_moved
        return st

    def stop(self, read_frames: Callable[[], Sequence[Frame]]) -> YawSearch | None:
        """The last look when tracking stops (``settle.at_stop``): a search over turns on the
        frames ``read_frames`` gives (read only then), for a turn the steps missed; the grasp
        that follows is planned on this pose. None when no search ran."""
        if not self.config.settle.at_stop:
            return None
        frames = read_frames()
        with self._lock:
            found = self.tracker.settle(frames)
        if found is not None:
            self.info.record_search(found)
            if found.accepted:
                self.moved = True
                self.info.T_total = np.round(self.tracker.T_total, 6)
        return found

    def no_frame(self, reason: str) -> None:
        """A camera brought no frame: the object is lost from view, its pose held, and the
        next step with frames tracks on from there."""
        self.info.status, self.info.reason = "lost", reason
        self.info.missed_frames += 1

    def fail(self, reason: str) -> None:
        """Tracking ended on an error."""
        self.info.status, self.info.reason = "error", reason

    def finish(self) -> None:
        """Tracking ended (``stopped``, unless it ended on an error)."""
        if self.info.status != "error":
            self.info.status = "stopped"

    def refine(
        self,
        scene: Any,  # splat.scene.GaussianScene: the tracked one, with as many Gaussians
        frames: Sequence[Frame],  # posed RGB-D frames of the scene after the move
        splat_config: Any,  # splat.config.SplatConfig
    ) -> Any:  # track.refine.RefineReport
        """Fill the surface the tracked move revealed and re-fit the region around it
        (:func:`track.refine.refine_after_move`, with the motion the info reports)."""
        from track.refine import refine_after_move

        with self._lock:
            return refine_after_move(
                scene, self.mask, self.info.T_total, frames, self.config, splat_config
            )
