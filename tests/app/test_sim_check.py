"""The benchmarks' ground-truth grasp checks (app.benches.eval.sim_check): the top grasps
close on the asked part, on a synthetic mug and on one small simulated scan."""

from __future__ import annotations

import numpy as np
import pytest

from app.benches.eval.sim_check import check_part, closes_on_truth, labelled_cloud
from grasp.scene_grasps import SCENE_GRASP_CONFIG, propose_on_scene
from grasp.synthetic import HANDLE
from tests.grasp.flat_mug import CAMS, flat_mug_scene


@pytest.fixture(scope="module")
def mug():
    pytest.importorskip("torch")
    return flat_mug_scene()


def test_top_grasps_close_on_the_handle(mug):
    scene, g, truth = mug
    part = np.flatnonzero(g.labels == HANDLE)
    res = propose_on_scene(
        scene, part, camera_positions=CAMS, table_plane=np.array([0.0, 0.0, 1.0, 0.0])
    )
    assert res.grasps, res.reason
    is_handle = truth.labels == HANDLE
    checks = [
        closes_on_truth(gr, truth.points, is_handle, SCENE_GRASP_CONFIG) for gr in res.grasps[:3]
    ]
    assert checks[0].ok, checks[0]
    assert sum(c.ok for c in checks) >= 2


@pytest.fixture(scope="module")
def sim_cloud(tmp_path_factory):
    from robot_io.dataset import load_dataset
    from robot_io.scan import ScanConfig
    from robot_io.sim.session import capture_dataset
    from robot_io.sim.spec import random_spec

    out = tmp_path_factory.mktemp("sim") / "seed0"
    capture_dataset(random_spec(0), out, scan=ScanConfig(frames=12))
    return labelled_cloud(load_dataset(out))


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("part", ["mug/handle", "screwdriver/handle"])
def test_top_grasp_closes_on_the_asked_part(sim_cloud, part):
    r = check_part(sim_cloud, part, top=1)
    assert r["present"], f"{part} not seen in the scan"
    assert r["grasps"] > 0, r["reason"]
    assert r["top1_ok"], r
