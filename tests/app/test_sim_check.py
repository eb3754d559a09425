"""The benchmarks' ground-truth grasp checks (app.benches.eval.sim_check): the top grasps
close on the asked part, on a synthetic mug and on one small simulated scan."""

from __future__ import annotations

import numpy as np
import pytest

from app.benches.eval.sim_check import check_part, closes_on_truth, labelled_cloud
from grasp.scene_grasps import SCENE_GRASP_CONFIG, propose_on_scene
from grasp.synthetic import HANDLE, synthetic_mug

CAMS = np.array(
    [[0.35, 0.0, 0.35], [0.0, 0.35, 0.35], [0.0, -0.35, 0.35], [0.05, 0.0, 0.5], [-0.3, 0, 0.3]]
)


@pytest.fixture(scope="module")
def mug():
    """A synthetic mug as flat, opaque Gaussians (a scene), and its dense truth (as in
    tests/grasp/test_scene_grasps.py)."""
    torch = pytest.importorskip("torch")
    from splat.scene import GaussianScene

    truth = synthetic_mug(20000, seed=1)
    g = synthetic_mug(4000, seed=2)
    # Splats (σ 2.5 mm across, 0.8 mm thick) lying on the surface.
    scene = GaussianScene(
        torch.as_tensor(g.points, dtype=torch.float32),
        quats=torch.as_tensor(g.quats, dtype=torch.float32),
        log_scales=torch.as_tensor(np.tile(np.log([0.0025, 0.0025, 0.0008]), (len(g.points), 1))),
        opacity_logits=torch.full((len(g.points),), 3.0),
    )
    return scene, g, truth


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
