"""On one small simulated scan, the top grasp closes on the asked ground-truth part."""

from __future__ import annotations

import pytest

from grasp.sim_check import check_part, labelled_cloud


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
