"""``graspsplats grasp`` on a small synthetic cloud, and the sampler on the real GPD mug."""

from __future__ import annotations

import json

import numpy as np

from app.cli import main
from grasp import GraspConfig, propose_grasps
from grasp.cloud import read_cloud, segment_plane, write_ply
from grasp.sampler import table_distances
from grasp.synthetic import synthetic_mug

MUG_CROP = (-0.012, -0.011, 0.692, 0.157, 0.146, 0.824)


def test_cli_writes_valid_json(tmp_path, capsys):
    sc = synthetic_mug(4000, seed=2)
    path = write_ply(tmp_path / "mug.ply", sc.points)
    png = tmp_path / "g.png"
    crop = "0.04,-0.03,0.01,0.09,0.03,0.1"  # the handle
    rc = main(
        [
            "grasp",
            str(path),
            "--crop",
            crop,
            "--top",
            "3",
            "--json",
            "--image",
            str(png),
            "--camera",
            "0.3,0,0.4",
            "--samples",
            "150",
        ]
    )
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"grasps", "seconds", "counts"}
    assert 1 <= len(out["grasps"]) <= 3, out.get("reason")
    g = out["grasps"][0]
    T = np.array(g["T_world_grasp"])
    assert T.shape == (4, 4) and np.allclose(T[3], [0, 0, 0, 1])
    assert 0 < g["width_m"] <= 0.08 and 0 <= g["score"] <= 1
    assert png.stat().st_size > 1000


def test_cli_empty_crop_gives_reason(tmp_path, capsys):
    path = write_ply(tmp_path / "mug.ply", synthetic_mug(1000).points)
    assert main(["grasp", str(path), "--crop", "5,5,5,6,6,6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["grasps"] == [] and "no points" in out["reason"]


def test_cli_text_query_needs_a_gaussian_scene(tmp_path, capsys):
    path = write_ply(tmp_path / "mug.ply", synthetic_mug(500).points)
    assert main(["grasp", str(path), "--object", "mug", "--part", "handle"]) == 1
    assert "need a Gaussian scene" in capsys.readouterr().err


def test_cli_grasps_a_queried_part_of_a_gaussian_scene(tmp_path, capsys):
    from splat.features import features_metadata
    from splat.features.sim_labels import SimLabelFeatures
    from splat.features.text_minilm import cached_minilm
    from splat.ply import save_scene
    from tests.splat.test_query import toy_scene

    enc = cached_minilm()
    scene, _ = toy_scene(enc.encode, enc.dim)
    scene.metadata["features"] = features_metadata(SimLabelFeatures(encoder=enc))
    save_scene(scene, tmp_path / "s")
    args = ["grasp", str(tmp_path / "s"), "--object", "mug", "--part", "handle", "--json"]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    # The part handed to the sampler is what the query selected: the 60 handle Gaussians.
    assert 0 < out["query"]["part"]["count"] <= 70
    assert out["counts"]["part_points"] == out["query"]["part"]["count"]
    assert out["grasps"] or out["reason"]
    args[3] = "zebra"
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["grasps"] == [] and out["reason"].startswith("query:")


def test_real_gpd_mug(gpd_mug_path):
    pts = read_cloud(gpd_mug_path)
    plane, _ = segment_plane(pts, towards=np.zeros(3))
    height = pts @ plane[:3] + plane[3]
    c = np.array(MUG_CROP)
    part = np.all((pts >= c[:3]) & (pts <= c[3:]), 1) & (height > 0.005) & (height < 0.25)
    cfg = GraspConfig(up=tuple(plane[:3]))
    r = propose_grasps(pts, part, camera_positions=np.zeros((1, 3)), table_plane=plane, config=cfg)
    assert len(r.grasps) >= 5, r.reason
    T = np.stack([g.T_world_grasp for g in r.grasps[:10]])
    assert table_distances(T, plane, cfg).min() >= 0.0  # no box below the table
    for g in r.grasps[:10]:
        assert g.antipodal
        assert np.all(g.contacts >= c[:3] - 0.005) and np.all(g.contacts <= c[3:] + 0.005)
        assert np.all(g.contacts @ plane[:3] + plane[3] > 0.004)  # on the mug, not the table
        assert np.degrees(np.arccos(np.clip(-g.approach @ plane[:3], -1, 1))) <= 45 + 1e-6
