"""The engine's drawer verbs executed on franky-sim: ``plan_open_drawer`` finds the way the
drawer opens and a hand across its handle's bar, the pull opens it (the simulator measures
how far) while its Gaussians slide with the hand, and ``plan_close_drawer`` pushes it to
its closed stop.

The scene is the short labelled scan's depth, back-projected (one Gaussian per 4 mm voxel),
and its query answers from the simulator's labels: a feature build takes minutes on a
2-core CPU, and the verbs are what is under test (the task bench's drawer row runs them on
built feature Gaussians). Every figure here depends on the simulator's ground truth.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

# The drawer's front faces the robot, at the side, as random_spec puts it.
SPEC = {
    "name": "drawer-test",
    "objects": [{"type": "cabinet", "name": "drawer", "xy_m": [0.62, -0.42], "yaw_deg": 180}],
}
VOXEL_M = 0.004


class _LabelQuery:
    """A scene query that answers from per-Gaussian ground-truth part names."""

    def __init__(self, scene, parts: np.ndarray):  # parts [N] str "object/part"
        from app.engine import AppConfig

        self.scene, self.parts, self.config = scene, parts, AppConfig().query

    def _sel(self, keep: np.ndarray, text: str, level: str):
        from splat.query import Selection

        idx = torch.as_tensor(np.flatnonzero(keep), dtype=torch.long)
        if len(idx) == 0:
            return Selection.nothing(f"no Gaussian labelled {text!r}", text=text, level=level)
        return Selection(idx, torch.ones(len(idx)), None, text, level)

    def object(self, text: str, negatives=(), instance=None):
        obj = np.array([p.split("/")[0] for p in self.parts])
        return self._sel(obj == text, text, "object")

    def part(self, text: str, obj, negatives=()):
        inside = np.zeros(len(self.parts), dtype=bool)
        inside[obj.indices.numpy()] = True
        tail = np.array([p.split("/")[-1] for p in self.parts])
        return self._sel(inside & (tail == text), text, "part")


def _labelled_scene(frames):
    """One Gaussian per voxel of the frames' back-projected depth, with its part name."""
    from robot_io.geometry import backproject
    from splat.scene import GaussianScene

    pts, names = [], []
    for f in frames:
        p, uv = backproject(f.depth, f.K, f.T_world_cam, stride=2)
        pid = f.labels.part_ids[uv[:, 1], uv[:, 0]]
        keep = np.array([n != "robot/arm" for n in f.labels.part_names])[pid]
        pts.append(p[keep])
        names.append(np.asarray(f.labels.part_names, dtype=object)[pid[keep]])
    pts, names = np.concatenate(pts), np.concatenate(names)
    _, first = np.unique(np.floor(pts / VOXEL_M).astype(np.int64), axis=0, return_index=True)
    pts, names = pts[first], names[first]
    scene = GaussianScene(
        torch.as_tensor(pts, dtype=torch.float32),
        log_scales=torch.full((len(pts), 3), float(np.log(VOXEL_M / 2))),
        opacity_logits=torch.full((len(pts),), 3.0),
    )
    return scene, names


@pytest.mark.sim
@pytest.mark.slow
def test_the_engine_opens_the_drawer_by_its_handle_and_pushes_it_shut(tmp_path):
    from app.engine import AppConfig, Engine
    from app.sources import SimSource, SimSourceConfig
    from robot_io.scan import ScanConfig
    from robot_io.sim.capture import capture_scan

    os.environ.setdefault("MUJOCO_GL", "egl")
    (tmp_path / "spec.json").write_text(json.dumps(SPEC))
    src = SimSource(SimSourceConfig(spec=str(tmp_path / "spec.json")))
    try:
        world = src.world
        frames = capture_scan(
            world, ScanConfig(frames=2, front_views=2), robot=src.robot
        )  # labelled: the test's ground truth
        scene, parts = _labelled_scene(frames)
        with Engine(src, AppConfig(features="none")) as eng:
            eng.scene = scene
            eng._query_engine = _LabelQuery(scene, parts)
            front = parts == "drawer/front"
            before = scene.means[torch.as_tensor(front)].mean(0).numpy().copy()

            opened = eng.plan_open_drawer(0.10)
            n = np.asarray(opened.plan.meta["n_world"])
            # The way it opens: the cabinet's +x (the truth), from the front's Gaussians.
            assert n @ world.object_pose("drawer")[:3, 0] > np.cos(np.deg2rad(3)), n
            assert opened.plan.meta.get("face_m") is not None  # a hand built on the bar
            res = eng.execute(opened.plan_hash)
            assert res.ok, (res.reason, res.log)
            pulled = world.drawer_opening("drawer")
            print(f"opened {pulled * 100:.1f} cm of 10 cm")  # the simulator's measurement
            assert pulled >= 0.08, pulled
            # The front's Gaussians slid with the pull, by about what the drawer moved.
            slid = scene.means[torch.as_tensor(front)].mean(0).numpy() - before
            assert abs(slid @ n - pulled) < 0.015, (slid, pulled)
            assert eng.state().hand["holding"] is None

            closing = eng.plan_close_drawer()
            print(closing.description)
            res = eng.execute(closing.plan_hash)
            assert res.ok, (res.reason, res.log)
            shut = world.drawer_opening("drawer")
            print(f"after the push: {shut * 100:.1f} cm open")
            assert shut <= 0.01, shut  # the task bench's "shut"
            back = scene.means[torch.as_tensor(front)].mean(0).numpy() - before
            assert np.linalg.norm(back) < 0.01, back  # and its Gaussians are back in
    finally:
        src.close()
