"""2-D trackers: LK with its forward-backward check, CoTracker's online plumbing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from robot_io.frame import Frame
from track.config import TrackConfig
from track.points import CoTrackerTracker, LKTracker, PointTracker, lk_track, make_tracker


def _texture(h: int = 120, w: int = 160, seed: int = 0) -> np.ndarray:  # [H,W] uint8
    import cv2

    rng = np.random.default_rng(seed)
    img = rng.uniform(0, 255, (h // 2, w // 2)).astype(np.float32)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_CUBIC).clip(0, 255).astype(np.uint8)


def _shift(img: np.ndarray, du: float, dv: float) -> np.ndarray:
    import cv2

    M = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(img, M, img.shape[::-1], flags=cv2.INTER_LINEAR)


# 160x120 test images: three pyramid levels would leave 20x15 pixels at the top.
SMALL = TrackConfig(lk_levels=1)


def _frame(gray: np.ndarray) -> Frame:
    h, w = gray.shape
    K = np.array([[100.0, 0, (w - 1) / 2], [0, 100.0, (h - 1) / 2], [0, 0, 1]])
    return Frame(np.repeat(gray[..., None], 3, 2), np.ones((h, w), np.float32), K, np.eye(4))


def test_lk_recovers_a_translation_and_flags_changed_points():
    a = _texture()
    b = _shift(a, 3.5, -2.0)
    # Points well inside, plus two whose neighbourhood is destroyed in the second image.
    pts = np.array([[55, 55], [80, 60], [120, 80], [60, 90], [30, 30], [130, 30]], np.float32)
    b[20:40, 120:145] = 0  # blank patch where the last point lands
    b[22:40, 25:45] = np.random.default_rng(5).integers(0, 255, (18, 20))
    new, ok, fb = lk_track(a, b, pts, SMALL)
    assert ok[:4].all()
    np.testing.assert_allclose(new[:4] - pts[:4], [[3.5, -2.0]] * 4, atol=0.15)
    assert not ok[5], "a point on a blank patch must fail the forward-backward check"
    assert fb[:4].max() < 0.5


def test_lk_tracker_protocol_points_stay_invalid():
    a = _texture()
    t = LKTracker(SMALL)
    assert isinstance(t, PointTracker)
    t.init(_frame(a), np.array([[40, 40], [158.5, 60]], np.float32))
    r = t.step(_frame(_shift(a, 4.0, 0.0)))
    assert r.valid.tolist() == [True, False]  # the second one left the image
    assert r.fresh and r.points.shape == (2, 2)
    r2 = t.step(_frame(_shift(a, 8.0, 0.0)))
    assert not r2.valid[1]
    np.testing.assert_allclose(r2.points[0], [48, 40], atol=0.2)


class TinyOnlineTracker(torch.nn.Module):
    """A randomly initialised stand-in with CoTrackerOnlinePredictor's call signature:
    a 3x3 conv, features bilinearly sampled at each query, a linear head giving a small
    offset and a visibility logit per frame."""

    def __init__(self, step: int = 4, seed: int = 0):
        super().__init__()
        torch.manual_seed(seed)
        self.step = step
        self.conv = torch.nn.Conv2d(3, 8, 3, padding=1)
        self.head = torch.nn.Linear(8, 3)
        self.queries: torch.Tensor | None = None
        self.calls: list[int] = []

    def forward(self, video_chunk, is_first_step=False, queries=None):
        _, T, _, H, W = video_chunk.shape
        if is_first_step:
            self.queries = queries
            return None, None
        self.calls.append(T)
        q = self.queries[0, :, 1:]  # [N,2] (u, v)
        feats = self.conv(video_chunk[0] / 255.0)  # [T,8,H,W]
        grid = torch.stack([q[:, 0] / (W - 1), q[:, 1] / (H - 1)], -1) * 2 - 1
        g = grid[None, None].expand(T, 1, -1, 2)
        f = torch.nn.functional.grid_sample(feats, g, align_corners=True)[:, :, 0]  # [T,8,N]
        out = self.head(f.permute(0, 2, 1))  # [T,N,3]
        tracks = q[None] + 2.0 * torch.tanh(out[..., :2])
        return tracks[None], (torch.sigmoid(out[..., 2]) > 0.2)[None]


def test_cotracker_plumbing_with_a_random_tiny_model():
    model = TinyOnlineTracker(step=4)
    tr = make_tracker("cotracker", model=model)
    assert isinstance(tr, CoTrackerTracker) and isinstance(tr, PointTracker)
    frames = [_frame(_shift(_texture(), k, 0)) for k in range(13)]
    pts = np.array([[40, 40], [80, 60], [120, 80]], np.float32)
    tr.init(frames[0], pts)
    assert model.queries.shape == (1, 3, 3) and float(model.queries[0, 0, 0]) == 0.0
    fresh = []
    for k in range(1, 13):
        r = tr.step(frames[k])
        fresh.append(r.fresh)
        assert r.points.shape == (3, 2) and r.valid.dtype == bool
        if r.fresh:
            assert r.frame is frames[k]  # the newest frame of the window
            assert np.abs(r.points - pts).max() <= 2.0 + 1e-5
        else:
            assert r.frame is not frames[k]  # stale: the positions belong to an older frame
    # The window of 2*step = 8 frames is first full at frame 7, then every step = 4 frames.
    assert [k + 1 for k, f in enumerate(fresh) if f] == [7, 11]
    assert model.calls == [8, 8]


def test_cotracker_loader_errors_are_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        make_tracker("cotracker", checkpoint=tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="unknown point tracker"):
        make_tracker("sift")
