"""``graspsplats grasp``: on a small synthetic cloud and a Gaussian scene, and its bad options
(refused by the parser, naming the option, before any work)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from grasp.cloud import write_ply
from grasp.synthetic import synthetic_mug
from tests.grasp.test_bad_inputs import PTS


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


BAD_OPTIONS = {
    "crop min above max": (["--crop", "0,0,1,1,1,0"], "--crop", "min is above its max"),
    "crop nan": (["--crop", "0,0,nan,1,1,1"], "--crop", "finite"),
    "crop five numbers": (["--crop", "0,0,0,1,1"], "--crop", "expected 6"),
    "crop words": (["--crop", "a,b,c,d,e,f"], "--crop", "expected 6"),
    "up zero": (["--up", "0,0,0"], "--up", "cannot be zero"),
    "up inf": (["--up", "0,0,inf"], "--up", "finite"),
    "camera nan": (["--camera", "nan,0,0"], "--camera", "finite"),
    "approach nan": (["--max-approach-deg", "nan"], "--max-approach-deg", "finite"),
    "approach zero": (["--max-approach-deg", "0"], "--max-approach-deg", "(0, 180]"),
    "approach above 180": (["--max-approach-deg", "200"], "--max-approach-deg", "(0, 180]"),
    "samples zero": (["--samples", "0"], "--samples", ">= 1"),
    "samples negative": (["--samples", "-5"], "--samples", ">= 1"),
    "top negative": (["--top", "-1"], "--top", ">= 0"),
    "seed negative": (["--seed", "-1"], "--seed", ">= 0"),
}


@pytest.mark.parametrize("name", sorted(BAD_OPTIONS))
def test_bad_grasp_option_is_refused_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture, name: str
) -> None:
    opts, option, problem = BAD_OPTIONS[name]
    path = write_ply(tmp_path / "c.ply", PTS)
    with pytest.raises(SystemExit) as info:
        main(["grasp", str(path), *opts])
    assert info.value.code == 2
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert f"argument {option}: " in last and problem in last, err
    assert "Traceback" not in err


def test_good_grasp_options_still_parse() -> None:
    from app.cli import build_parser

    args = build_parser().parse_args(
        ["grasp", "c.ply", "--max-approach-deg", "-1", "--top", "0", "--crop", "0,0,0,0,1,1"]
    )
    assert args.max_approach_deg == -1.0  # negative: any approach, as documented
    assert args.top == 0 and args.crop == (0.0, 0.0, 0.0, 0.0, 1.0, 1.0)
