"""The engine's tracking thread over a live source: the last look when tracking stops, and
a camera that stops delivering frames (the pose is held, and tracking goes on after)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch

from app.engine import AppConfig, Engine, Event, QueryResult
from app.sources import Source
from robot_io.camera import NoFrameError
from splat.query import Selection
from tests.track.test_settle import CFG, _errors_at_mug, _gaussian_scene, _mug, _rendered, _turn
from track.rigid import transform

TRACK = replace(
    CFG, max_cameras=0, mask_scale=1.0, lk_levels=1, settle=replace(CFG.settle, search=False)
)


class _TurnedMugSource(Source):
    """A live source showing the mug of ``world`` turned by ``turn_deg`` (set by the test);
    while ``stalled``, its cameras bring no frame."""

    kind = "dataset"
    description = "turned mug"
    T_world_base = np.eye(4)

    def __init__(self, world, mask):
        self.world, self.mask, self.turn_deg, self.t = world, mask, 0.0, 0.0
        self.stalled = False

    def scan(self, progress=None):
        return []

    def live_frames(self, cameras=None):
        if self.stalled:
            raise NoFrameError("camera 'left': no frame (stream stopped)")
        self.t += 0.1
        frames = _rendered(self.world, self.turn_deg, self.mask, stamp=self.t)
        return [f for f in frames if cameras is None or f.camera in cameras]


def _tracking(eng: Engine, scene, mask) -> None:
    eng.scene = scene
    idx = torch.nonzero(mask).reshape(-1)
    sel = Selection(indices=idx, scores=torch.ones(len(idx)), text="mug")
    eng.query_result = QueryResult("mug", "", sel, None, (), "test")
    eng.track_start()


def _until(condition, what: str, timeout_s: float = 60.0) -> None:
    t_end = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < t_end, f"timed out waiting for {what}"
        time.sleep(0.02)


def _stopped(eng: Engine) -> dict:
    eng.track_stop()
    _until(lambda: not eng.tracking, "tracking to stop")
    return eng.state().track


def test_engine_settles_when_tracking_stops():
    """The engine's last look when tracking stops: a turn the steps missed (the mug turned
    in one jump, with the search between steps switched off) is found, and the track info
    and the scene's Gaussians say so."""
    scene, mask = _gaussian_scene()
    src = _TurnedMugSource(scene.clone(), mask)
    with Engine(src, AppConfig(features="none", track=TRACK, track_rate_hz=20.0)) as eng:
        _tracking(eng, scene, mask)
        src.turn_deg = 150.0
        time.sleep(0.5)
        info = _stopped(eng)
    assert info["settle"]["accepted"], info["settle"]
    assert info["searches"] == 1 and info["turns_applied"] == 1  # the in-step search is off
    t_err, r_err = _errors_at_mug(np.asarray(info["T_total"]), _turn(150.0))
    assert r_err < 8.0 and t_err < 0.01, (r_err, t_err)
    moved = scene.means[mask].numpy().astype(np.float64)
    expected = transform(_turn(150.0), _mug(step=0.003))
    assert float(np.median(np.linalg.norm(moved - expected, axis=1))) < 0.01


def test_a_stalled_camera_makes_tracking_lost_and_it_resumes():
    scene, mask = _gaussian_scene()
    src = _TurnedMugSource(scene.clone(), mask)
    infos: list[dict] = []
    with Engine(src, AppConfig(features="none", track=TRACK, track_rate_hz=20.0)) as eng:
        eng.add_listener(lambda e: infos.append(e.data["info"]) if _is_track(e) else None)
        _tracking(eng, scene, mask)
        _until(lambda: any(i["steps"] >= 2 for i in infos), "two steps with frames")
        src.stalled = True
        _until(lambda: infos[-1]["missed_frames"] >= 3, "three reads without a frame")
        lost = infos[-1]
        assert lost["status"] == "lost" and lost["reason"].startswith("no frame: camera 'left'")
        assert eng.tracking  # still running: nothing crashed
        steps = lost["steps"]
        src.stalled = False
        _until(lambda: infos[-1]["steps"] >= steps + 2, "two steps once frames are back")
        assert infos[-1]["status"] in ("ok", "stale"), infos[-1]
        info = _stopped(eng)
    assert info["status"] == "stopped" and info["missed_frames"] >= 3
    # The mug stood still throughout: the held pose is where it was.
    t_err, r_err = _errors_at_mug(np.asarray(info["T_total"]), np.eye(4))
    assert r_err < 1.0 and t_err < 0.003, (r_err, t_err)


def _is_track(e: Event) -> bool:
    return e.kind == "track" and "info" in e.data
