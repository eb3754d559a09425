"""Live tracking of one object's Gaussians: sample, track, lift, filter, solve, apply.

Per tracking camera: the object's Gaussians are rendered into the camera (alpha and depth);
where they cover the image, agree with the live depth (nothing in front) and away from the
silhouette, ``goodFeaturesToTrack`` picks up to ``num_points`` points. Each step the 2-D
tracker moves them, they are lifted to 3-D with the live depth and filtered
(:mod:`track.lift`), all cameras' correspondences are stacked and solved by weighted Kabsch
in RANSAC (:mod:`track.rigid`), and the motion is applied to the object's Gaussians in place.

Every point keeps its position on the object at the *reference* pose (the pose when tracking
started), so each solve gives the whole motion since the start rather than one more
increment: errors of single steps do not add up in 3-D. A solve that too few points agree
with, or that leaves a large residual, or that moves implausibly far in one step, is
reported as ``"lost"`` and nothing is applied. Points are re-sampled (from the mask at the
tracked pose) when too few survive.

The 2-D solve is then refined against the live depth (:mod:`track.icp`: the object's model,
:mod:`track.model`, ICP'd onto the depth of its region), which anchors the pose to the model
so that a long motion does not fall behind; the tracked points are re-anchored to the
refined pose. When the 2-D solve is lost, the same refinement from the pose predicted at
constant velocity (then from the last pose) may recover the step
(``TrackStep.source == "icp"``).

A uniformly coloured mug that turns looks unchanged to the 2-D tracker except for its
handle, so step-to-step tracking can miss most of a turn. Once the object rests (after a
move, or every ``settle.every_s``), :meth:`ObjectTracker.settle` searches turns about the
vertical against the live depth (:func:`track.settle.search_yaw`) and applies a clearly
better one (``TrackStep.settle``); the engine runs it once more when tracking stops.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from robot_io.frame import Frame
from splat.render import render_object
from splat.scene import GaussianScene
from track.config import TrackConfig
from track.icp import IcpResult, refine_pose
from track.lift import filter_points, lift_points
from track.model import model_surface, visible_fraction
from track.points import LKTracker, PointTracker, to_gray
from track.rigid import (
    RigidUpdate,
    extrapolate_motion,
    ransac_rigid,
    stack_correspondences,
    transform,
)
from track.settle import YawSearch, search_yaw

TrackerFactory = Callable[[TrackConfig], PointTracker]


@dataclass(frozen=True)
class ObjectMask:
    """The object rendered into one camera, at the frame's resolution."""

    mask: np.ndarray  # [H,W] bool: where points may be sampled
    alpha: np.ndarray  # [H,W] float32 rendered alpha of the object's Gaussians
    depth: np.ndarray  # [H,W] float32 rendered depth [m] (0 where alpha is 0)


def object_mask(
    scene: GaussianScene,
    mask: torch.Tensor,  # [N] bool
    frame: Frame,
    config: TrackConfig = TrackConfig(),
) -> ObjectMask:
    """Where the object is visible in ``frame``: rendered alpha above ``mask_alpha``, eroded
    away from the silhouette, and where the live depth agrees with the rendered one."""
    import cv2

    alpha, depth = render_object(
        scene, mask, frame.K, frame.T_world_cam, frame.width, frame.height, config.mask_scale
    )
    m = alpha > config.mask_alpha
    if config.mask_erode_px > 0:
        k = 2 * config.mask_erode_px + 1
        m = cv2.erode(m.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    live = frame.depth
    m &= (live > 0) & (np.abs(live - depth) < config.mask_depth_tol_m)
    return ObjectMask(mask=m, alpha=alpha, depth=depth)


def sample_points(
    gray: np.ndarray,  # [H,W] uint8
    mask: np.ndarray,  # [H,W] bool
    count: int,
    config: TrackConfig = TrackConfig(),
    avoid: np.ndarray | None = None,  # [K,2] (u, v) already tracked: sample away from them
) -> np.ndarray:  # [M,2] float32 (u, v), M <= count
    """Well-textured points (Shi-Tomasi corners) inside ``mask``."""
    import cv2

    m = mask.astype(np.uint8) * 255
    if avoid is not None and len(avoid) and config.feature_min_distance_px > 0:
        r = max(1, round(config.feature_min_distance_px))
        for u, v in np.asarray(avoid).reshape(-1, 2):
            if np.isfinite(u) and np.isfinite(v):
                cv2.circle(m, (round(float(u)), round(float(v))), r, 0, -1)
    if count <= 0 or not m.any():
        return np.zeros((0, 2), np.float32)
    pts = cv2.goodFeaturesToTrack(
        gray,
        maxCorners=int(count),
        qualityLevel=config.feature_quality,
        minDistance=config.feature_min_distance_px,
        mask=m,
        blockSize=3,
    )
    return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2).astype(np.float32)


@dataclass
class _CameraState:
    tracker: PointTracker
    uv: np.ndarray  # [M,2] last known 2-D positions
    p_ref: np.ndarray  # [M,3] the points on the object at the reference pose (world) [m]
    p_prev: np.ndarray  # [M,3] last lifted positions (nan = unknown) [m]
    alive: np.ndarray  # [M] bool
    sampled: int  # points at the last (re-)sampling
    age: int = 0  # steps since the last (re-)sampling


@dataclass(frozen=True)
class TrackStep:
    """What one tracking step did."""

    status: str  # "ok" (applied), "lost" (nothing applied), "stale" (no new 2-D estimate)
    reason: str  # why lost ("" when ok; when source is "icp", why the 2-D solve was not used)
    T_step: np.ndarray  # [4,4] motion applied to the Gaussians this step (identity if not ok)
    T_total: np.ndarray  # [4,4] motion of the object since tracking started (world -> world)
    update: RigidUpdate | None  # the solve (its T is the total motion), None if none ran
    points: int  # correspondences that passed the filters
    inliers: int
    resampled: tuple[str, ...]  # cameras whose points were re-sampled after this step
    seconds: float  # wall time of the step [s]
    cpu_s: float  # process CPU time of the step [s]
    per_camera: dict[str, int] = field(default_factory=dict)  # filtered points per camera
    icp: IcpResult | None = None  # the refinement against the live depth, None if none ran
    source: str = ""  # what the applied motion came from: "tracks", "tracks+icp", "icp", ""
    # The search over turns about the vertical once the object came to rest (None if none
    # ran this step); when accepted, its turn is part of T_step.
    settle: YawSearch | None = None


class ObjectTracker:
    """Tracks the Gaussians ``mask`` of ``scene`` in one or more cameras and moves them.

    ``start(frames)`` samples points in one frame per tracking camera (matched by
    ``Frame.camera``); ``step(frames)`` tracks them into the next frames and, when the
    solve is trusted, applies the motion to the scene in place
    (``GaussianScene.apply_rigid``).
    """

    def __init__(
        self,
        scene: GaussianScene,
        mask: torch.Tensor | np.ndarray,  # [N] bool
        config: TrackConfig = TrackConfig(),
        *,
        tracker_factory: TrackerFactory = LKTracker,
    ):
        mask = torch.as_tensor(np.asarray(mask) if not torch.is_tensor(mask) else mask)
        if mask.dtype != torch.bool or mask.shape != (len(scene),):
            raise ValueError(
                f"ObjectTracker: mask must be bool [{len(scene)}], got {mask.dtype} "
                f"{tuple(mask.shape)}"
            )
        if not bool(mask.any()):
            raise ValueError("ObjectTracker: the selection is empty; select the object first")
        self.scene = scene
        self.mask = mask.to(scene.device)
        self.config = config
        self.tracker_factory = tracker_factory
        self.T_total = np.eye(4)
        self.cameras: dict[str, _CameraState] = {}
        self.lost_steps = 0
        self.steps = 0
        # The surface the refinement registers, at the reference pose (made in start()).
        self.model_ref: np.ndarray | None = None
        self.start_alignment: IcpResult | None = None  # the model's alignment in start()
        self._rng = np.random.default_rng(config.seed)
        # The last applied poses (up to predict.span_steps + 1) as (frame time [s], step, T_total),
        # for the prediction.
        self._applied: list[tuple[float, int, np.ndarray]] = []
        self._recent: list[np.ndarray] = []  # T_total after each recent applied step
        self._moved = False  # a step moved the object (or was lost) since the last search
        self._t_searched = 0.0  # frame time of the last search (or of the start) [s]

    def mask_means(self) -> np.ndarray:  # [M,3] float64
        """The object's Gaussian centres now."""
        return self.scene.means[self.mask].detach().cpu().numpy().astype(np.float64)

    # --- sampling -----------------------------------------------------------------------
    def _sample(self, frame: Frame, state: _CameraState | None) -> _CameraState:
        """(Re-)sample points in ``frame`` at the current pose; keeps ``state``'s live ones."""
        cfg = self.config
        om = object_mask(self.scene, self.mask, frame, cfg)
        gray = to_gray(frame.rgb)
        keep_uv = np.zeros((0, 2), np.float32)
        keep_ref, keep_prev = np.zeros((0, 3)), np.zeros((0, 3))
        if state is not None:
            a = state.alive
            keep_uv, keep_ref, keep_prev = state.uv[a], state.p_ref[a], state.p_prev[a]
        new_uv = sample_points(gray, om.mask, cfg.num_points - len(keep_uv), cfg, keep_uv)
        p_new, ok = lift_points(new_uv, frame.depth, frame.K, frame.T_world_cam, cfg)
        new_uv, p_new = new_uv[ok], p_new[ok]
        # Back to the reference pose, so that every solve yields the motion since the start.
        T_inv = np.linalg.inv(self.T_total)
        ref_new = p_new @ T_inv[:3, :3].T + T_inv[:3, 3]
        uv = np.concatenate([keep_uv, new_uv]).astype(np.float32)
        tracker = self.tracker_factory(cfg)
        tracker.init(frame, uv)
        return _CameraState(
            tracker=tracker,
            uv=uv,
            p_ref=np.concatenate([keep_ref, ref_new]),
            p_prev=np.concatenate([keep_prev, p_new]),
            alive=np.ones(len(uv), bool),
            sampled=len(uv),
        )

    def start(self, frames: Sequence[Frame]) -> dict[str, int]:
        """Sample points in each camera's ``frame`` and keep the ``config.max_cameras`` with
        the most; returns the points per kept camera."""
        self.cameras = {}
        if self.config.icp.every and self.model_ref is None:
            p = (
                model_surface(self.scene, self.mask, self.config)
                if self.config.icp.model_views
                else self.mask_means()
            )
            if self.config.icp.align_at_start:
                # The reconstruction may sit a little off what the tracking cameras see
                # (scan poses, Gaussians' spread); the model is aligned to their depth once,
                # so later corrections measure the motion, not that offset. The Gaussians
                # themselves are not moved.
                fit = refine_pose(p, self.T_total, frames, self.config)
                self.start_alignment = fit
                if fit.accepted:
                    p = p @ fit.T_correction[:3, :3].T + fit.T_correction[:3, 3]
            T_inv = np.linalg.inv(self.T_total)
            self.model_ref = p @ T_inv[:3, :3].T + T_inv[:3, 3]
        for f in frames:
            self.cameras[f.camera] = self._sample(f, None)
        self._applied = [(_stamp(frames), self.steps, self.T_total.copy())]
        self._recent, self._moved, self._t_searched = [], False, _stamp(frames)
        k = self.config.max_cameras
        if 0 < k < len(self.cameras):
            # Most points first; ties keep the order the frames came in.
            best = sorted(self.cameras, key=lambda n: -self.cameras[n].sampled)[:k]
            self.cameras = {n: s for n, s in self.cameras.items() if n in best}
        return {name: s.sampled for name, s in self.cameras.items()}

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras ``step`` expects a frame from (those ``start`` kept)."""
        return tuple(self.cameras)

    def _needs_resample(self, s: _CameraState) -> bool:
        cfg = self.config
        s.age += 1
        if s.age <= cfg.resample_cooldown_steps:
            return False
        need = max(cfg.resample_fraction * s.sampled, cfg.resample_min_points)
        return int(s.alive.sum()) < min(need, cfg.num_points)

    # --- tracking -----------------------------------------------------------------------
    def step(self, frames: Sequence[Frame]) -> TrackStep:
        """Track into ``frames`` (one per camera given to :meth:`start`) and apply the motion."""
        t0, c0 = time.perf_counter(), time.process_time()
        cfg = self.config
        if not self.cameras:
            raise RuntimeError("ObjectTracker.step: call start(frames) first")
        self.steps += 1
        by_cam = {f.camera: f for f in frames}
        unknown = sorted(set(by_cam) - set(self.cameras))
        if unknown:
            raise ValueError(f"ObjectTracker.step: cameras {unknown} were not started")
        pairs, owners, per_camera, fresh_frames = [], [], {}, {}
        for name, frame in by_cam.items():
            s = self.cameras[name]
            tr = s.tracker.step(frame)
            if not tr.fresh:
                continue
            fresh_frames[name] = tr.frame
            s.uv = tr.points.copy()
            s.alive &= tr.valid
            f = tr.frame  # lift with the depth of the frame the 2-D positions belong to
            p_cur, ok = lift_points(s.uv, f.depth, f.K, f.T_world_cam, cfg)
            keep = filter_points(p_cur, s.alive & ok, s.p_prev, cfg)
            s.p_prev = np.where(ok[:, None], p_cur, np.nan)
            idx = np.nonzero(keep)[0]
            pairs.append((s.p_ref[idx], p_cur[idx], None))
            owners.append((name, idx, p_cur[idx]))
            per_camera[name] = len(idx)
        if not pairs:
            return self._result("stale", "", None, 0, (), t0, c0, per_camera)
        src, dst, w, cam = stack_correspondences(pairs)
        n = len(src)
        upd = None
        if n >= cfg.min_inliers:
            upd = ransac_rigid(
                src,
                dst,
                w,
                iterations=cfg.ransac_iterations,
                threshold_m=cfg.ransac_threshold_m,
                rng=self._rng,
            )
        reason = self._check(upd, n)
        icp, T_new, source = None, None, ""
        views = list(fresh_frames.values())
        T_total_before = self.T_total.copy()
        if not reason:
            T_new, source = upd.T, "tracks"
            if cfg.icp.every and self.steps % cfg.icp.every == 0:
                tracks = (src[upd.inliers], dst[upd.inliers])
                icp = refine_pose(self.model_ref, upd.T, views, cfg, tracks)
                if icp.accepted:
                    T_new, source = icp.T, "tracks+icp"
        elif cfg.icp.every and cfg.recover.enabled:
            T_pred = self.predict(_stamp(views)) if cfg.predict.enabled else self.T_total
            seen = visible_fraction(transform(T_pred, self.model_ref), views, cfg)
            if seen < cfg.recover.min_visible:
                # Behind an occluder the live surface is a sliver that fits many poses; the
                # pose is held and the step reported lost rather than drifted.
                reason = f"{reason}; occluded ({seen:.0%} of its front seen)"
            else:
                icp = refine_pose(self.model_ref, T_pred, views, cfg)
                if not icp.accepted and T_pred is not self.T_total:
                    icp = refine_pose(self.model_ref, self.T_total, views, cfg)
                if icp.accepted:
                    T_new, source = icp.T, "icp"
        if T_new is not None:
            T_step = T_new @ np.linalg.inv(self.T_total)
            self.scene.apply_rigid(torch.as_tensor(T_step, dtype=torch.float32), self.mask)
            self.T_total = T_new
            keep = self.config.predict.span_steps
            self._applied = [*self._applied[-keep:], (_stamp(views), self.steps, T_new.copy())]
            if not reason:
                # Points the accepted motion disagrees with have slipped off the object.
                for k, (name, idx, _) in enumerate(owners):
                    s = self.cameras[name]
                    s.alive[idx[~upd.inliers[cam == k]]] = False
                for name, s in self.cameras.items():
                    in_step = np.zeros(len(s.alive), bool)
                    for nm, idx, _ in owners:
                        if nm == name:
                            in_step[idx] = True
                    s.alive &= in_step
            if icp is not None and icp.accepted and cfg.icp.reanchor:
                T_inv = np.linalg.inv(T_new)
                for name, idx, p_cur in owners:
                    self.cameras[name].p_ref[idx] = p_cur @ T_inv[:3, :3].T + T_inv[:3, 3]
            if reason:
                reason = f"2-D solve lost ({reason}); recovered by ICP"
        else:
            T_step = np.eye(4)
            self.lost_steps += 1
        settle = self._settle(T_step if T_new is not None else None, views)
        resampled = []
        for name, f in fresh_frames.items():
            if settle is not None and settle.accepted:
                resampled.append(name)  # settle() sampled them afresh
            elif self._needs_resample(self.cameras[name]):
                self.cameras[name] = self._sample(f, self.cameras[name])
                resampled.append(name)
        if settle is not None and settle.accepted:
            T_step = self.T_total @ np.linalg.inv(T_total_before)
        status = "ok" if T_new is not None else "lost"
        return self._result(
            status,
            reason,
            upd,
            n,
            tuple(resampled),
            t0,
            c0,
            per_camera,
            T_step=T_step,
            icp=icp,
            source=source,
            settle=settle,
        )

    def _settle(self, T_step: np.ndarray | None, views: list[Frame]) -> YawSearch | None:
        """Keeps the poses of the last steps (``T_step`` None: the step was lost) and, once
        the object rests after a move, or has rested ``settle.every_s`` since the last
        search, runs :meth:`settle`."""
        cfg = self.config
        if T_step is None:
            self._recent, self._moved = [], True
            return None
        self._recent = [*self._recent, self.T_total.copy()][-(cfg.settle.rest_steps + 1) :]
        if len(self._recent) <= cfg.settle.rest_steps:
            return None
        window = self._recent[-1] @ np.linalg.inv(self._recent[0])
        if not self._small(window, cfg.settle.rest_deg, cfg.settle.rest_m):
            self._moved = True
            return None
        if not cfg.settle.search:
            return None
        waited = _stamp(views) - self._t_searched
        if not self._moved and not (cfg.settle.every_s > 0 and waited >= cfg.settle.every_s):
            return None
        return self.settle(views)

    def settle(self, frames: Sequence[Frame]) -> YawSearch | None:
        """Search turns of the object about the vertical against ``frames`` (one per kept
        camera, :func:`track.settle.search_yaw`) and apply the best one if it is clearly
        better; the cameras' points are then sampled afresh (they were lifted at the wrong
        turn). None when there is no model to search with (ICP off)."""
        if not (self.config.icp.every and self.model_ref is not None):
            return None
        views = [f for f in frames if f.camera in self.cameras]
        found = search_yaw(self.model_ref, self.T_total, views, self.config)
        if found.accepted:
            T_turn = found.T @ np.linalg.inv(self.T_total)
            self.scene.apply_rigid(torch.as_tensor(T_turn, dtype=torch.float32), self.mask)
            self.T_total = found.T.copy()
            self._applied = [(_stamp(views), self.steps, self.T_total.copy())]
            for f in views:
                self.cameras[f.camera] = self._sample(f, None)
        self._recent, self._moved, self._t_searched = [], False, _stamp(views)
        return found

    def _small(self, T: np.ndarray, max_deg: float, max_m: float) -> bool:
        """Whether the motion ``T`` turns the object less than ``max_deg`` and moves its
        centre less than ``max_m``."""
        step = RigidUpdate(T, np.zeros(0, bool), 0.0)
        shift = float(np.linalg.norm(self._last_dst_shift(T)))
        return step.rotation_deg < max_deg and shift < max_m

    def predict(self, stamp: float) -> np.ndarray:  # [4,4]
        """The total motion at frame time ``stamp`` if the object goes on at its mean velocity
        over the last applied poses (``T_total`` itself when there are fewer than two)."""
        if len(self._applied) < 2:
            return self.T_total
        (t0, k0, T0), (t1, k1, T1) = self._applied[0], self._applied[-1]
        if t1 > t0 and stamp >= t1:
            fraction = (stamp - t1) / (t1 - t0)
        else:  # no usable stamps: one step is one interval
            fraction = (self.steps - k1) / max(1, k1 - k0)
        # The cap counts the span's mean step, not the whole span.
        fraction = min(fraction, self.config.predict.max_ahead_steps / max(1, k1 - k0))
        if fraction <= 0:
            return self.T_total
        return extrapolate_motion(T0, T1, self._centre(), fraction)

    def _check(self, upd: RigidUpdate | None, n: int) -> str:
        """Why the solve must not be applied ("" when it may be)."""
        cfg = self.config
        if upd is None:
            return f"too few points ({n} < {cfg.min_inliers})"
        if upd.n_inliers < cfg.min_inliers:
            return f"too few inliers ({upd.n_inliers} < {cfg.min_inliers})"
        if upd.n_inliers < cfg.min_inlier_fraction * n:
            return f"inliers {upd.n_inliers}/{n} below {cfg.min_inlier_fraction:.0%}"
        if upd.residual_m > cfg.max_residual_m:
            return f"residual {upd.residual_m * 1000:.1f} mm > {cfg.max_residual_m * 1000:.1f} mm"
        T_step = upd.T @ np.linalg.inv(self.T_total)
        step = RigidUpdate(T_step, upd.inliers, upd.residual_m)
        if step.rotation_deg > cfg.max_step_rotation_deg:
            return f"step rotation {step.rotation_deg:.0f}° > {cfg.max_step_rotation_deg:.0f}°"
        # The step's largest point displacement, over the points it moves.
        moved = np.linalg.norm(self._last_dst_shift(T_step), axis=-1)
        if moved > cfg.max_step_m:
            return f"step motion {moved * 100:.1f} cm > {cfg.max_step_m * 100:.1f} cm"
        return ""

    def _centre(self) -> np.ndarray:  # [3] float64
        """The object's centre now (the mean of its Gaussians)."""
        return self.scene.means[self.mask].detach().mean(0).cpu().numpy().astype(np.float64)

    def _last_dst_shift(self, T_step: np.ndarray) -> np.ndarray:
        """Displacement [3] of the object's centre (the mean of its Gaussians) under T_step."""
        c = self._centre()
        return T_step[:3, :3] @ c + T_step[:3, 3] - c

    def _result(
        self,
        status: str,
        reason: str,
        upd: RigidUpdate | None,
        n: int,
        resampled: tuple[str, ...],
        t0: float,
        c0: float,
        per_camera: dict[str, int],
        T_step: np.ndarray | None = None,
        icp: IcpResult | None = None,
        source: str = "",
        settle: YawSearch | None = None,
    ) -> TrackStep:
        return TrackStep(
            status=status,
            reason=reason,
            T_step=np.eye(4) if T_step is None else T_step,
            T_total=self.T_total.copy(),
            update=upd,
            points=n,
            inliers=0 if upd is None else upd.n_inliers,
            resampled=resampled,
            seconds=time.perf_counter() - t0,
            cpu_s=time.process_time() - c0,
            per_camera=per_camera,
            icp=icp,
            source=source,
            settle=settle,
        )


def _stamp(frames: Sequence[Frame]) -> float:
    """The latest capture time of ``frames`` [s] (0 when none)."""
    return max((float(f.stamp) for f in frames), default=0.0)
