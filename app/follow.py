"""The scene follows the robot: Gaussians the hand holds ride with it, a drawer's slide with
the pull, and an object let go is looked at once at rest.

No new scan is needed: while the hand holds an object, :class:`HandRider` reads the hand's
pose at a rate and moves the object's Gaussians by the hand's motion since it closed
(``T_world_ee(t) @ inv(T_world_ee(close))``); a drawer's Gaussians move by the hand's motion
along the pull direction only. After a release, :func:`settle_at_rest` runs the tracker's
re-localisation (:meth:`app.tracking.TrackingSession.stop`) on live frames, which corrects
a slip in the fingers the hand's pose cannot see.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from robot_io.frame import Frame


@dataclass(frozen=True)
class FollowConfig:
    """How the scene follows what the robot does."""

    ride_rate_hz: float = 10.0
    """How often the held Gaussians are moved with the hand during a motion [Hz] (the
    view draws each move; the last one at the release is exact)."""
    settle: bool = True
    """After a release, look for the object at rest in the live cameras and correct its
    Gaussians' pose (the tracker's search over turns, with a short ICP)."""
    refine: bool = False
    """Right after an object was put down or a drawer moved, re-optimise the region it left
    and the one it came to (:func:`track.refine.refine_after_move`). Off: the next
    ``refine`` (the app's Re-optimise) does it; it takes ~20-50 s on a 2-core CPU."""
    look_in_hand: bool = False
    """After a grasp's lift, look at the held object in the live cameras and move its
    Gaussians to where it sits in the hand. Off: on seed 10 it brought a mug pushed 15 mm
    by the fingers to 7.7 mm of the truth, but with it the CLI's pick-place test landed
    7.5 cm off once (the fingers around the handle are in the depth it aligns to)."""
    # A look corrects the pose by at most this much in all, in passes of at most the angle:
    # a grasp's fingers pushed a mug 15 mm in the hand, past the tracker's per-step limit
    # (TrackConfig.icp.max_correction_m) [m, deg]
    look_max_correction_m: float = 0.03
    look_max_correction_deg: float = 15.0
    look_passes: int = 3  # ICP passes of a look, until one corrects less than 2 mm
    front_part: str = "front"
    """The part of a drawer that slides with its handle, found by the part query."""

    def __post_init__(self) -> None:
        if self.look_passes < 1:
            raise ValueError(f"FollowConfig.look_passes must be >= 1, got {self.look_passes}")
        if not (np.isfinite(self.ride_rate_hz) and self.ride_rate_hz > 0):
            raise ValueError(f"FollowConfig.ride_rate_hz must be > 0, got {self.ride_rate_hz}")


def hand_motion(
    T_world_ee0: np.ndarray,  # [4, 4] the hand when it closed
    T_world_ee: np.ndarray,  # [4, 4] the hand now
    axis: np.ndarray | None = None,  # [3] unit: keep only the translation along it
) -> np.ndarray:  # [4, 4] world -> world
    """The motion of what the hand holds since it closed: the hand's own motion, or (a
    drawer on its slide) the hand's translation along ``axis``."""
    if axis is None:
        return T_world_ee @ np.linalg.inv(T_world_ee0)
    M = np.eye(4)
    M[:3, 3] = axis * float((T_world_ee[:3, 3] - T_world_ee0[:3, 3]) @ axis)
    return M


class HandRider:
    """Moves the Gaussians ``mask`` of ``scene`` with the hand from now on.

    ``hand_pose() -> T_world_ee [4, 4]`` reads the hand; ``on_move(T_total)`` is told each
    applied motion (the total since the start). ``lock`` (the engine's scene lock) is held
    while the Gaussians move. :meth:`start` runs a reader thread at ``rate_hz``; :meth:`stop`
    ends it and applies the hand's last pose.
    """

    def __init__(
        self,
        scene: Any,  # splat.scene.GaussianScene
        mask: torch.Tensor,  # [N] bool
        hand_pose: Callable[[], np.ndarray],
        *,
        axis: np.ndarray | None = None,  # [3]: slide along it only (a drawer)
        rate_hz: float = 10.0,
        lock: contextlib.AbstractContextManager | None = None,
        on_move: Callable[[np.ndarray], None] | None = None,
    ):
        self.scene, self.mask = scene, mask
        self._hand_pose = hand_pose
        self._axis = None if axis is None else np.asarray(axis, dtype=np.float64)
        self._period_s = 1.0 / rate_hz
        self._lock = lock if lock is not None else contextlib.nullcontext()
        self._on_move = on_move
        self._T0 = np.asarray(hand_pose(), dtype=np.float64)
        self.T_start = self._T0  # [4, 4] the hand's measured pose when the ride started
        self.T_total = np.eye(4)  # the motion applied so far (world -> world)
        self.error: str | None = None  # why the reader stopped early
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._update_lock = threading.Lock()

    def update(self) -> np.ndarray:  # [4, 4]
        """Move the Gaussians to follow the hand's pose now; the total motion."""
        with self._update_lock:
            T = hand_motion(self._T0, np.asarray(self._hand_pose()), self._axis)
            delta = T @ np.linalg.inv(self.T_total)
            if np.allclose(delta, np.eye(4), atol=1e-6):
                return self.T_total
            with self._lock:
                if len(self.scene) != len(self.mask):  # rebuilt meanwhile: not ours to move
                    raise RuntimeError("the scene changed while the hand held the object")
                self.scene.apply_rigid(
                    torch.as_tensor(delta, dtype=torch.float32), self.mask.to(self.scene.device)
                )
            self.T_total = T
        if self._on_move is not None:
            self._on_move(T)
        return T

    def start(self) -> HandRider:
        self._thread = threading.Thread(target=self._run, name="hand-rider", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                self.update()
            except Exception as e:  # the motion goes on; the last update says what it can
                self.error = f"{type(e).__name__}: {e}"
                return

    def stop(self) -> np.ndarray:  # [4, 4]
        """Stop reading the hand and apply its last pose; the total motion."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self.error is None:
            try:
                self.update()
            except Exception as e:
                self.error = f"{type(e).__name__}: {e}"
        return self.T_total


def fall_to_rest(
    centre_m: np.ndarray,  # [3] the let-go object's centre now (world)
    T_moved: np.ndarray,  # [4, 4] its motion since it was grasped (world -> world)
    T_planned: np.ndarray | None = None,  # [4, 4] the motion the plan put it down by
) -> np.ndarray:  # [4, 4] world -> world: a drop straight down
    """Where a let-go object falls: straight down to the height the plan meant it to rest at
    (a place releases ``place_clearance_m`` above it), or to the height it was grasped at;
    never up."""
    start = np.linalg.inv(T_moved) @ np.append(centre_m, 1.0)  # where it stood
    rest = start if T_planned is None else T_planned @ start
    F = np.eye(4)
    F[2, 3] = min(0.0, float(rest[2] - centre_m[2]))
    return F


@dataclass
class Settled:
    """What the look at rest after a release found."""

    centre_m: np.ndarray  # [3] the object's Gaussian centre now (world) [m]
    T_correction: np.ndarray  # [4, 4] the motion the look applied (identity: none)
    correction_m: float  # how far it moved the object's centre [m]
    fitness: float  # the ICP's fitness against the live depth (0: no look)
    reason: str = ""  # why nothing was applied ("" when the correction was)

    def as_dict(self) -> dict:
        return {
            "centre_m": np.round(self.centre_m, 4).tolist(),
            "correction_m": round(self.correction_m, 4),
            "fitness": round(self.fitness, 3),
            "applied": not self.reason,
            "reason": self.reason,
        }


def settle_at_rest(
    scene: Any,  # splat.scene.GaussianScene
    mask: torch.Tensor,  # [N] bool: the object's Gaussians, where the hand put them
    frames: Sequence[Frame],  # live frames of the cameras, the object still
    track_config: Any,  # track.config.TrackConfig
    config: FollowConfig = FollowConfig(),
    *,
    lock: contextlib.AbstractContextManager | None = None,
) -> Settled:
    """Re-localise a still object: its rendered surface (:func:`track.model.model_surface`)
    aligned to the live depth by the tracker's ICP (:func:`track.icp.refine_pose`), in up to
    ``look_passes`` passes, each applied to its Gaussians when the ICP accepts it."""
    from dataclasses import replace

    from track.icp import refine_pose
    from track.model import model_surface

    lock = lock if lock is not None else contextlib.nullcontext()
    icp = replace(
        track_config.icp,
        max_correction_m=config.look_max_correction_m,
        max_correction_deg=config.look_max_correction_deg,
    )
    track_config = replace(track_config, icp=icp)
    m = mask.to(scene.device)
    T, fitness, reason = np.eye(4), 0.0, ""
    c = None  # the object's centre before the look
    for k in range(max(1, config.look_passes)):
        with lock:
            p = model_surface(scene, m, track_config)
        c = p.mean(0) if c is None else c
        fit = refine_pose(p, np.eye(4), frames, track_config)
        fitness = fit.fitness
        if not fit.accepted:
            reason = "" if k else fit.reason  # a later pass refusing keeps the earlier ones
            break
        T_c = np.asarray(fit.T_correction, dtype=np.float64)
        T_all = T_c @ T
        if np.linalg.norm(T_all[:3, :3] @ c + T_all[:3, 3] - c) > config.look_max_correction_m:
            reason = "" if k else f"correction over {config.look_max_correction_m * 100:g} cm"
            break
        with lock:
            scene.apply_rigid(torch.as_tensor(T_c, dtype=torch.float32), m)
        T = T_c @ T
        if fit.correction_m < 0.002:
            break
    with lock:
        centre = scene.means.detach()[m].double().mean(0).cpu().numpy()
    back = np.linalg.inv(T)
    moved = 0.0 if reason else float(np.linalg.norm(centre - (back[:3, :3] @ centre + back[:3, 3])))
    return Settled(centre, T, moved, fitness, reason)


class PlanFollower:
    """The riders of one plan's execution: one starts when the hand closes on something
    (``start_rider()``, None when nothing is to ride) and stops when it opens; ``rider``
    rides from the start when the hand already holds something, which had ridden
    ``T_before`` [4, 4] before this plan."""

    def __init__(
        self,
        start_rider: Callable[[], HandRider | None],
        rider: HandRider | None = None,
        T_before: np.ndarray | None = None,
    ):
        self._start_rider = start_rider
        self.rider = rider
        self._T_before = np.eye(4) if T_before is None else np.asarray(T_before)
        # (mask [N] bool, motion since the hand closed [4, 4]) of what the hand let go
        self.released: tuple[torch.Tensor, np.ndarray] | None = None
        self.T_held: np.ndarray | None = None  # the still-held object's motion since its grasp
        # [4, 4] the hand's measured pose when it closed (None: no ride started at a close):
        # where the hand really holds the object, which a place must carry from
        self.T_closed: np.ndarray | None = None
        self.moved = False  # some Gaussians rode
        self.rode = rider is not None  # a rider ran (the view split them off)

    def on_step(self, i: int, step: Any) -> None:
        """``Executor.execute``'s ``on_step``: a close starts a ride, an open ends it."""
        from robot_io.plans import Close, Open

        if isinstance(step, Close) and self.rider is None:
            self.rider, self._T_before = self._start_rider(), np.eye(4)
            self.rode |= self.rider is not None
            self.T_closed = None if self.rider is None else self.rider.T_start
        elif isinstance(step, Open) and self.rider is not None:
            T = self.rider.stop() @ self._T_before
            self.moved |= not np.allclose(T, np.eye(4), atol=1e-6)
            self.released, self.rider = (self.rider.mask, T), None

    def stop(self) -> None:
        """The plan ended (or failed): a rider still on rides no further."""
        if self.rider is not None:
            self.T_held = self.rider.stop() @ self._T_before
            self.moved |= not np.allclose(self.T_held, np.eye(4), atol=1e-6)
            self.rider = None
