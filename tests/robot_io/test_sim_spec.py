"""Scene specs and random arrangements (no simulator needed)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from robot_io.scan import ScanConfig, bezier_through, scan_camera_poses
from robot_io.sim.objects import OBJECT_TYPES, footprint_radius_m
from robot_io.sim.spec import SpecError, load_spec, parse_spec, random_spec


def _good() -> dict:
    return {
        "name": "one-mug",
        "objects": [
            {
                "type": "mug",
                "name": "cup",
                "xy_m": [0.5, 0.1],
                "yaw_deg": 30,
                "size": {"radius_m": 0.05},
            }
        ],
    }


def test_spec_round_trips_through_json(tmp_path):
    spec = parse_spec(_good())
    path = tmp_path / "scene.json"
    path.write_text(json.dumps(spec.to_json()))
    again = load_spec(path)
    assert again == spec
    assert again.object("cup").size == {"radius_m": 0.05}


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda d: d["objects"][0].update(type="teapot"), r"objects\[0\]\.type"),
        (lambda d: d["objects"][0]["size"].update(radius_mm=4), "radius_mm"),
        (lambda d: d["objects"][0]["size"].update(radius_m=-1), "radius_m"),
        (lambda d: d["objects"][0].pop("xy_m"), "xy_m"),
        (lambda d: d["objects"].append(dict(d["objects"][0])), "unique"),
        (lambda d: d["objects"][0].update(xy_m=[0.5]), "xy_m"),
        (lambda d: d["objects"][0].update(xy_m=[0.5, float("nan")]), "finite"),
        (lambda d: d.update(objects=[]), "non-empty"),
        (lambda d: d.update(lights=[]), "lights"),
    ],
)
def test_bad_specs_name_the_field(edit, words):
    d = _good()
    edit(d)
    with pytest.raises(SpecError, match=words):
        parse_spec(d)


def test_bad_json_names_the_file(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text("{not json")
    with pytest.raises(SpecError, match=r"broken\.json"):
        load_spec(path)
    with pytest.raises(SpecError, match="not found"):
        load_spec(tmp_path / "absent.json")


@pytest.mark.parametrize("seed", range(6))
def test_random_arrangements_are_reproducible_and_do_not_overlap(seed):
    a, b = random_spec(seed), random_spec(seed)
    assert a == b
    objs = a.objects
    assert {o.type for o in objs} >= {"mug", "screwdriver", "pan", "toy_block", "cabinet"}
    for i, p in enumerate(objs):
        for q in objs[i + 1 :]:
            gap = math.dist(p.xy_m, q.xy_m)
            assert gap > footprint_radius_m(p.type, p.size) + footprint_radius_m(q.type, q.size)
    assert random_spec(seed) != random_spec(seed + 1)


def test_every_type_has_named_parts():
    for kind in OBJECT_TYPES.values():
        assert kind.parts and set(kind.colors) == set(kind.parts)


def test_bezier_passes_through_its_waypoints():
    way = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0.5], [0, 1, 1.0]])
    curve = bezier_through(way, 301)
    assert np.allclose(curve[0], way[0]) and np.allclose(curve[-1], way[-1])
    for w in way[1:-1]:
        assert np.min(np.linalg.norm(curve - w, axis=1)) < 0.01
    steps = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    assert steps.max() < 1.5 * steps.mean()  # even in arc length


def test_scan_poses_look_at_the_target():
    cfg = ScanConfig(frames=12)
    poses = scan_camera_poses(cfg)
    assert poses.shape == (12, 4, 4)
    for T in poses:
        to_target = np.asarray(cfg.target_m) - T[:3, 3]
        assert np.allclose(T[:3, 2], to_target / np.linalg.norm(to_target), atol=1e-9)
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
        assert T[2, 3] > cfg.target_m[2] + 0.3
