"""2-D point trackers behind one protocol: ``init(frame, points)`` then ``step(frame)``.

- :class:`LKTracker` (default): OpenCV pyramidal Lucas-Kanade from the previous frame to the
  current one, every point checked by tracking it back (forward-backward error).
- :class:`CoTrackerTracker`: the online CoTracker model (Karaev et al.), as the paper uses.
  Its weights come from a local file (:func:`load_cotracker`); any module with the online
  predictor's call signature can stand in (the tests use a tiny randomly initialised one).
  The online model works on windows: it returns new positions every ``model.step`` frames,
  for the newest frame of its window, so its results lag by up to ``step - 1`` frames and
  :attr:`Tracks.frame` says which frame they belong to.

Points are ``(u, v)`` pixel coordinates (u = column, v = row), OpenCV convention (pixel
centres at integers). A point once invalid stays invalid: callers re-sample instead.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from robot_io.frame import Frame
from track.config import TrackConfig


@dataclass(frozen=True)
class Tracks:
    """Where the tracked points are in ``frame``."""

    points: np.ndarray  # [M,2] float32 (u, v) [px]
    valid: np.ndarray  # [M] bool: tracked confidently and inside the image
    frame: Frame  # the frame these positions are in (LK: the current one)
    fresh: bool = True  # False: no new estimate this step (a windowed tracker between windows)


@runtime_checkable
class PointTracker(Protocol):
    """A stateful 2-D point tracker over a live image stream."""

    def init(self, frame: Frame, points: np.ndarray) -> None:
        """Start tracking ``points [M,2]`` (u, v) of ``frame``; forgets earlier points."""

    def step(self, frame: Frame) -> Tracks:
        """Track the points into the next ``frame``."""


def to_gray(rgb: np.ndarray) -> np.ndarray:  # [H,W,3] uint8 -> [H,W] uint8
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


def lk_track(
    gray_prev: np.ndarray,  # [H,W] uint8
    gray_cur: np.ndarray,  # [H,W] uint8
    points: np.ndarray,  # [M,2] float32 (u, v) in gray_prev
    config: TrackConfig = TrackConfig(),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # [M,2] float32, [M] bool, [M] float32 [px]
    """Pyramidal LK from ``gray_prev`` to ``gray_cur`` with a forward-backward check.

    Returns the new positions, whether each point is valid (found both ways, back within
    ``config.fb_max_px`` of its start, inside the image) and the forward-backward error.
    """
    import cv2

    pts = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 1, 2)
    m = len(pts)
    if m == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool), np.zeros(0, np.float32)
    win = (config.lk_window_px, config.lk_window_px)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, config.lk_max_iterations, 0.01)
    fwd, st_f, _ = cv2.calcOpticalFlowPyrLK(
        gray_prev, gray_cur, pts, None, winSize=win, maxLevel=config.lk_levels, criteria=crit
    )
    back, st_b, _ = cv2.calcOpticalFlowPyrLK(
        gray_cur, gray_prev, fwd, None, winSize=win, maxLevel=config.lk_levels, criteria=crit
    )
    fwd, back = fwd.reshape(m, 2), back.reshape(m, 2)
    fb = np.linalg.norm(back - pts.reshape(m, 2), axis=1).astype(np.float32)
    h, w = gray_cur.shape
    inside = (fwd[:, 0] >= 0) & (fwd[:, 0] <= w - 1) & (fwd[:, 1] >= 0) & (fwd[:, 1] <= h - 1)
    ok = (st_f.reshape(m) == 1) & (st_b.reshape(m) == 1) & (fb <= config.fb_max_px) & inside
    ok &= np.isfinite(fwd).all(1)
    return fwd.astype(np.float32), ok, fb


class LKTracker:
    """OpenCV pyramidal Lucas-Kanade, frame to frame, forward-backward checked."""

    def __init__(self, config: TrackConfig = TrackConfig()):
        self.config = config
        self._gray: np.ndarray | None = None
        self._points = np.zeros((0, 2), np.float32)
        self._valid = np.zeros(0, bool)

    def init(self, frame: Frame, points: np.ndarray) -> None:
        self._gray = to_gray(frame.rgb)
        self._points = np.asarray(points, np.float32).reshape(-1, 2).copy()
        self._valid = np.ones(len(self._points), bool)

    def step(self, frame: Frame) -> Tracks:
        if self._gray is None:
            raise RuntimeError("LKTracker.step: call init(frame, points) first")
        gray = to_gray(frame.rgb)
        idx = np.nonzero(self._valid)[0]
        new, ok, _ = lk_track(self._gray, gray, self._points[idx], self.config)
        self._points[idx[ok]] = new[ok]
        self._valid[idx[~ok]] = False
        self._gray = gray
        return Tracks(self._points.copy(), self._valid.copy(), frame)


def load_cotracker(checkpoint: str | Path, *, device: str = "cpu", window_len: int = 16):
    """The online CoTracker predictor with weights from a local ``checkpoint`` file.

    Needs the ``cotracker`` package (not on PyPI: ``pip install
    git+https://github.com/facebookresearch/co-tracker`` or a local clone); the weights
    (e.g. ``scaled_online.pth``) are never downloaded here.
    """
    path = Path(checkpoint)
    if not path.is_file():
        raise FileNotFoundError(
            f"CoTracker weights not found at {path}; download scaled_online.pth from the "
            "co-tracker releases and pass its path (nothing is downloaded automatically)"
        )
    try:
        from cotracker.predictor import CoTrackerOnlinePredictor
    except ImportError as e:
        raise ImportError(
            "the CoTracker backend needs the `cotracker` package: pip install "
            "git+https://github.com/facebookresearch/co-tracker (or a local clone); "
            "use the default 'lk' tracker otherwise"
        ) from e
    return CoTrackerOnlinePredictor(checkpoint=str(path), window_len=window_len).to(device)


class CoTrackerTracker:
    """Online CoTracker behind the :class:`PointTracker` protocol.

    ``model`` follows ``cotracker.predictor.CoTrackerOnlinePredictor``: an attribute
    ``step`` (half the window) and ``model(video [1,T,3,H,W] float 0..255, is_first_step,
    queries [1,M,3] (t, u, v)) -> (tracks [1,T',M,2] | None, visible [1,T',M] | None)``.
    The first call with ``is_first_step=True`` only registers the queries; afterwards the
    model is fed the newest ``2 * step`` frames every ``step`` frames.
    """

    def __init__(self, model, *, device: str = "cpu"):
        self.model = model
        self.device = device
        self.step_frames = int(model.step)
        self._buffer: deque[Frame] = deque(maxlen=2 * self.step_frames)
        self._since = 0
        self._last: Tracks | None = None

    def init(self, frame: Frame, points: np.ndarray) -> None:
        import torch

        pts = np.asarray(points, np.float32).reshape(-1, 2)
        queries = torch.zeros(1, len(pts), 3)
        queries[0, :, 1:] = torch.from_numpy(pts)  # t = 0: the points live in this frame
        self._buffer.clear()
        self._buffer.append(frame)
        self._since = 0
        self.model(self._video([frame]), is_first_step=True, queries=queries.to(self.device))
        self._last = Tracks(pts.copy(), np.ones(len(pts), bool), frame)

    def _video(self, frames: list[Frame]):  # -> [1,T,3,H,W] float32 0..255
        import torch

        v = np.stack([f.rgb for f in frames]).astype(np.float32)
        return torch.from_numpy(v).permute(0, 3, 1, 2)[None].to(self.device)

    def step(self, frame: Frame) -> Tracks:
        import torch

        if self._last is None:
            raise RuntimeError("CoTrackerTracker.step: call init(frame, points) first")
        self._buffer.append(frame)
        self._since += 1
        if self._since < self.step_frames or len(self._buffer) < 2 * self.step_frames:
            return Tracks(self._last.points, self._last.valid, self._last.frame, fresh=False)
        self._since = 0
        with torch.no_grad():
            tracks, visible = self.model(self._video(list(self._buffer)))
        pts = tracks[0, -1].detach().cpu().numpy().astype(np.float32)  # newest frame
        vis = visible[0, -1].detach().cpu().numpy().astype(bool)
        h, w = frame.height, frame.width
        inside = (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)
        valid = self._last.valid & vis & inside & np.isfinite(pts).all(1)
        self._last = Tracks(pts, valid, self._buffer[-1])
        return self._last


def make_tracker(name: str, config: TrackConfig = TrackConfig(), **kw) -> PointTracker:
    """``"lk"`` -> :class:`LKTracker`; ``"cotracker"`` -> :class:`CoTrackerTracker` from
    ``checkpoint=PATH`` (or an already built ``model=``)."""
    if name == "lk":
        return LKTracker(config)
    if name == "cotracker":
        model = kw.get("model")
        if model is None:
            if "checkpoint" not in kw:
                raise ValueError("make_tracker('cotracker') needs checkpoint=PATH or model=")
            model = load_cotracker(kw["checkpoint"], device=kw.get("device", "cpu"))
        return CoTrackerTracker(model, device=kw.get("device", "cpu"))
    raise ValueError(f"unknown point tracker {name!r}; use 'lk' or 'cotracker'")
