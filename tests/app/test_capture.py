"""``graspsplats capture``: a simulated scan through franky, written as a data set."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from app.cli import main
from robot_io.dataset import load_dataset


@pytest.mark.sim
def test_capture_writes_a_dataset_that_loads(tmp_path, capsys):
    out = tmp_path / "scan"
    assert main(["capture", "--seed", "3", "--frames", "4", "--out", str(out)]) == 0
    ds = load_dataset(out)
    cams = [f.camera for f in ds.frames]
    assert cams == ["left", "right", "wrist", "wrist", "wrist", "wrist"]
    wrist = [f for f in ds.frames if f.camera == "wrist"]
    # The arm really moved between captures.
    steps = [
        np.linalg.norm(a.T_world_cam[:3, 3] - b.T_world_cam[:3, 3])
        for a, b in itertools.pairwise(wrist)
    ]
    assert min(steps) > 0.02
    for f in ds.frames:
        assert f.labels is not None and (f.depth > 0).mean() > 0.9
        assert f.rgb.shape == (480, 640, 3)
    scene = ds.meta["scene"]
    assert scene["name"] == "random-3"
    assert set(scene["ground_truth"]["T_world_obj"]) == {o["name"] for o in scene["objects"]}
    assert "wrote 6 frames" in capsys.readouterr().out
    json.dumps(ds.meta)  # stays JSON


def test_capture_refuses_bad_arguments_before_starting(tmp_path, capsys):
    assert main(["capture", "--frames", "1", "--out", str(tmp_path / "x")]) == 1
    assert "--frames" in capsys.readouterr().err
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "something.txt").write_text("keep me")
    assert main(["capture", "--frames", "3", "--out", str(taken)]) == 1
    assert (taken / "something.txt").read_text() == "keep me"
    bad = tmp_path / "bad.json"
    bad.write_text('{"objects": [{"type": "teapot", "xy_m": [0.5, 0]}]}')
    assert main(["capture", "--scene", str(bad), "--out", str(tmp_path / "y")]) == 1
    assert "teapot" in capsys.readouterr().err
