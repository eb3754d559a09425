"""A picture of each approved plan, for the run's folder: the scene's Gaussians rendered
from a camera that frames the plan's hand path, with the hand's poses drawn on it in
order and numbered (``plans/<plan hash, 12>.png`` beside ``history.jsonl``).

The picture is made from a copy of the Gaussians taken when the approval is issued (the
engine's ``approved`` event, just before the motion), on a thread of its own, so that the
motion never waits for it.
"""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PictureConfig:
    """How a plan's picture is framed and drawn."""

    width_px: int = 480
    height_px: int = 360
    fov_deg: float = 55.0  # horizontal field of view
    # From the path's centre towards the camera (world; normalised): in front of the table,
    # to the side and above, so that the approach and the lift are both seen.
    view_dir: tuple[float, float, float] = (0.85, 0.45, 0.75)
    extent_factor: float = 2.5  # camera distance = this x the path's largest extent, ...
    min_distance_m: float = 0.55  # ... at least this [m]
    axis_m: float = 0.05  # each pose's approach axis is drawn this long [m]
    min_opacity: float = 0.02  # fainter Gaussians are left out of the render
    queued: int = 8  # approvals waiting for their picture at most (more are left out)


def hand_poses(plan: Any, fk: Any = None) -> list[tuple[str, np.ndarray]]:
    """(label, ``T_world_ee`` [4, 4]) of each of the plan's moves in order; a joint move's
    pose by ``fk(q) -> T_base_ee`` when given, else left out. A pose where the hand closes
    or opens is labelled so ("approach, closes")."""
    from robot_io.plans import Close, Move, MoveJoints, Open

    out: list[tuple[str, np.ndarray]] = []
    for step in plan.steps:
        if isinstance(step, Move):
            out.append((step.label, plan.T_world_base @ np.asarray(step.T_base_ee)))
        elif isinstance(step, MoveJoints) and fk is not None:
            out.append((step.label, plan.T_world_base @ np.asarray(fk(step.q_rad))))
        elif isinstance(step, (Close, Open)) and out:
            label, T = out[-1]
            out[-1] = (f"{label}, {'closes' if isinstance(step, Close) else 'opens'}", T)
    return out


def plan_picture(
    gaussians: dict[str, Any],  # means [N,3], quats [N,4], log_scales [N,3], opacities [N],
    # colors [N,3]: torch tensors (a copy of the scene's)
    poses: list[tuple[str, np.ndarray]],  # hand_poses()
    title: str,
    config: PictureConfig = PictureConfig(),
) -> np.ndarray:  # [H, W, 3] uint8 RGB
    """The Gaussians rendered from a camera framing ``poses``, the poses drawn in order (a
    line through them, each one numbered, its approach axis), ``title`` across the top."""
    import cv2
    import torch

    from robot_io.geometry import look_at
    from splat.raster import rasterize

    w, h = config.width_px, config.height_px
    p = np.array([T[:3, 3] for _, T in poses]) if poses else np.zeros((1, 3))  # [P, 3]
    centre = (p.min(0) + p.max(0)) / 2
    d = max(config.min_distance_m, config.extent_factor * float(np.ptp(p, 0).max()))
    view = np.asarray(config.view_dir, np.float64)
    T_world_cam = look_at(centre + d * view / np.linalg.norm(view), centre)
    f = (w / 2) / np.tan(np.radians(config.fov_deg) / 2)
    K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
    keep = gaussians["opacities"] >= config.min_opacity
    with torch.no_grad():
        out = rasterize(
            *(gaussians[k][keep] for k in ("means", "quats", "log_scales", "opacities", "colors")),
            torch.as_tensor(K, dtype=torch.float32),
            torch.as_tensor(np.linalg.inv(T_world_cam), dtype=torch.float32),
            w,
            h,
            background=torch.full((3,), 0.12),
        )
    img = np.ascontiguousarray((out.rgb.clamp(0, 1).cpu().numpy() * 255).astype(np.uint8))

    def pixel(p_world: np.ndarray) -> tuple[int, int] | None:
        pc = np.linalg.inv(T_world_cam) @ np.append(p_world, 1.0)
        if pc[2] <= 1e-3:
            return None
        u = K @ (pc[:3] / pc[2])
        return round(float(u[0])), round(float(u[1]))

    centres = [pixel(T[:3, 3]) for _, T in poses]
    path = np.array([c for c in centres if c is not None], np.int32)
    if len(path) > 1:
        cv2.polylines(img, [path], False, (255, 200, 0), 2, cv2.LINE_AA)
    labelled: list[tuple[int, int]] = []  # where labels went: one at the same place goes below
    for k, ((label, T), c) in enumerate(zip(poses, centres, strict=True)):
        tip = pixel(T[:3, 3] + config.axis_m * T[:3, 2])
        if c is None:
            continue
        if tip is not None:
            cv2.line(img, c, tip, (0, 220, 255), 2, cv2.LINE_AA)
        closes = label.endswith("closes")
        cv2.circle(img, c, 6, (255, 60, 40) if closes else (255, 200, 0), -1, cv2.LINE_AA)
        at = (c[0] + 8, c[1] - 6)
        while any(abs(at[0] - x) < 40 and abs(at[1] - y) < 13 for x, y in labelled):
            at = (at[0], at[1] + 13)
        labelled.append(at)
        text = f"{k + 1} {label}"
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1)
        box = (at[0] - 2, at[1] - th - 2), (at[0] + tw + 2, at[1] + base)
        cv2.rectangle(img, *box, (0, 0, 0), -1)
        cv2.putText(img, text, at, cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255,) * 3, 1, cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (w, 22), (0, 0, 0), -1)
    ascii_title = title.encode("ascii", "replace").decode()
    cv2.putText(img, ascii_title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255,) * 3, 1)
    return img


def write_png(image: np.ndarray, path: Path) -> Path:  # [H, W, 3] uint8 RGB
    """``image`` as the PNG ``path``, written beside it and renamed over it."""
    import cv2

    from robot_io.files import write_file_atomic

    ok, data = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
    if not ok:
        raise ValueError(f"{path}: the picture could not be encoded as PNG")
    return write_file_atomic(path, data.tobytes())


class PlanPictures:
    """An engine listener: on each ``approved`` event, a copy of the scene's Gaussians and
    the plan go to a thread that writes ``folder/<plan hash, 12>.png``."""

    def __init__(self, engine: Any, folder: Path, config: PictureConfig = PictureConfig()):
        self.engine, self.folder, self.config = engine, Path(folder), config
        self._queue: queue.Queue = queue.Queue(maxsize=config.queued)
        self._fk = None
        self.written: list[Path] = []
        self._thread = threading.Thread(target=self._work, name="plan-pictures", daemon=True)
        self._thread.start()

    def __call__(self, ev: Any) -> None:  # app.engine.Event
        if ev.kind != "approved" or ev.data.get("prepared") is None:
            return
        prepared = ev.data["prepared"]
        if prepared.plan is None or self.engine.scene is None:
            return
        with self.engine.scene_lock:  # the motion moves some of them from now on
            s = self.engine.scene
            copy = {
                "means": s.means.detach().cpu().clone(),
                "quats": s.quats.detach().cpu().clone(),
                "log_scales": s.log_scales.detach().cpu().clone(),
                "opacities": s.opacities.detach().cpu().clone(),
                "colors": s.colors.detach().cpu().clone(),
            }
        n = self.config.queued
        try:
            self._queue.put_nowait((prepared, copy))
        except queue.Full:
            log.warning("plan %s: no picture (%d wait already)", prepared.plan_hash[:12], n)

    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            prepared, gaussians = item
            try:
                self.written.append(self._picture(prepared, gaussians))
            except Exception:  # a picture is a record; the robot's run goes on without it
                log.exception("plan %s: the picture failed", prepared.plan_hash[:12])

    def _picture(self, prepared: Any, gaussians: dict) -> Path:
        from app.operator_words import plan_goal

        poses = hand_poses(prepared.plan, self._joint_fk(prepared.plan))
        title = f"plan {prepared.plan_hash[:12]}: {plan_goal(prepared.plan)}"
        img = plan_picture(gaussians, poses, title, self.config)
        self.folder.mkdir(exist_ok=True)
        return write_png(img, self.folder / f"{prepared.plan_hash[:12]}.png")

    def _joint_fk(self, plan: Any):
        from robot_io.plans import MoveJoints

        if not any(isinstance(s, MoveJoints) for s in plan.steps):
            return None
        if self._fk is None:
            from robot_io.reach import ReachChecker

            self._fk = ReachChecker().fk
        return self._fk

    def close(self, timeout_s: float = 60.0) -> None:
        """Finish the pictures asked for (waiting ``timeout_s`` at most), then stop."""
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            return  # the thread is a daemon: it ends with the program
        self._thread.join(timeout_s)
