"""Empty query results name the stage that dropped everything, its numbers and a value to
try; applying that value yields a selection (the suggestion is honest)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import torch

from splat.query import QueryConfig, SceneQuery, Selection
from tests.splat.feature_fakes import TableTextEncoder
from tests.splat.test_query import passthrough_scene

WORDS = ["mug", "object", "things", "filler"]


def weak_mug_scene(cosines: np.ndarray, spacing_m: float = 0.004, seed: int = 0):
    """A dense table (cosine 0 to "mug") and, above it, a blob of Gaussians whose decoded
    feature has cosine ``cosines[i]`` to "mug" (the rest "filler"); the blob's points lie on
    a grid ``spacing_m`` apart."""
    enc = TableTextEncoder(WORDS)
    e = enc.encode(WORDS)
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.3, 0.3, (3000, 2)), np.zeros(3000)]
    side = int(np.ceil(np.sqrt(len(cosines))))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)
    blob = np.c_[grid[: len(cosines)] * spacing_m, np.full(len(cosines), 0.1)]
    c = torch.tensor(cosines, dtype=torch.float32)[:, None]
    lat = torch.cat([e[3].expand(len(table), -1), c * e[0] + (1 - c**2).sqrt() * e[3]])
    return passthrough_scene(np.concatenate([table, blob]), lat), enc


def applied(scene, enc, config: QueryConfig, sel: Selection) -> QueryConfig:
    tip = sel.info["suggestion"]
    assert tip is not None, sel.reason
    assert f"({tip.setting}" in sel.reason or f"{tip.setting})" in sel.reason, sel.reason
    field = tip.setting.removeprefix("QueryConfig.")
    assert getattr(config, field) is None or getattr(config, field) == tip.current
    return replace(config, **{field: tip.suggested})


def test_below_the_similarity_floor_suggests_the_floor_that_keeps_a_cluster() -> None:
    cos = np.linspace(0.40, 0.60, 40)  # all beat the negatives (cosine 0), none reach 0.65
    scene, enc = weak_mug_scene(cos)
    cfg = QueryConfig()
    sel = SceneQuery(scene, enc, cfg).object("mug")
    assert sel.empty and sel.info["stage"] == "similarity floor"
    assert sel.info["above_threshold"] == 40 and sel.info["above_floor"] == 0
    assert "0.60" in sel.reason and "0.65" in sel.reason
    assert "QueryConfig.min_similarity" in sel.reason
    tip = sel.info["suggestion"]
    # The 10 best (a DBSCAN core's worth) start at cosine 0.554: 0.55 keeps those 10.
    assert tip.suggested == 0.55 and tip.keeps == int((cos >= 0.55).sum()) == 10
    assert "lower the floor to 0.55 to keep the 10 Gaussians" in sel.reason
    fixed = SceneQuery(scene, enc, applied(scene, enc, cfg, sel)).object("mug")
    assert not fixed.empty and fixed.reason is None and len(fixed) <= tip.keeps
    assert tip.to_dict() == {
        "stage": "similarity floor",
        "setting": "QueryConfig.min_similarity",
        "current": 0.65,
        "suggested": 0.55,
        "keeps": 10,
        "what": "Gaussians",
    }


def test_absent_word_names_both_stages_and_suggests_nothing() -> None:
    scene, enc = weak_mug_scene(np.full(20, 0.5))
    sel = SceneQuery(scene, enc).object("object")  # a negative itself: never beats them
    assert sel.empty and sel.info["stage"] == "similarity floor"
    assert sel.info["suggestion"] is None and "not in the scene" in sel.reason
    assert "nor beats the negatives" in sel.reason


def test_below_the_threshold_suggests_the_threshold_that_keeps_a_cluster() -> None:
    cos = np.linspace(0.30, 0.50, 30)  # scores 0.93-0.987 against two negatives at T=0.1
    scene, enc = weak_mug_scene(cos)
    cfg = QueryConfig(min_similarity=-1.0, object_threshold=0.995)
    sel = SceneQuery(scene, enc, cfg).object("mug")
    assert sel.empty and sel.info["stage"] == "object threshold"
    assert sel.info["above_threshold"] == 0 and sel.info["above_floor"] == len(scene)
    assert "τ=0.995" in sel.reason and "QueryConfig.object_threshold" in sel.reason
    tip = sel.info["suggestion"]
    p = float(torch.softmax(torch.tensor([cos[-10], 0.0, 0.0]) / 0.1, 0)[0])
    assert tip.suggested < p and tip.keeps >= 10 and tip.current == 0.995
    want = f"lower the object threshold to {tip.suggested:.2f} to keep the {tip.keeps}"
    assert want in sel.reason
    fixed = SceneQuery(scene, enc, applied(scene, enc, cfg, sel)).object("mug")
    assert not fixed.empty and fixed.reason is None
    # Honest: the count is what that threshold keeps.
    assert fixed.info["above_threshold"] == tip.keeps


def test_scattered_gaussians_suggest_the_dbscan_radius_that_clusters_them() -> None:
    scene, enc = weak_mug_scene(np.full(16, 0.9), spacing_m=0.05)  # a 4x4 grid, 5 cm apart
    cfg = QueryConfig()
    q = SceneQuery(scene, enc, cfg)
    sel = q.object("mug")
    assert sel.empty and sel.info["stage"] == "DBSCAN clustering"
    assert sel.info["kept"] == 16 and "no cluster" in sel.reason
    assert sel.info["eps_m"] < 0.05  # the radius used, from the table's spacing
    tip = sel.info["suggestion"]
    # 3 points (itself and 2 grid neighbours 5 cm away) make a core point: 5 cm, rounded up.
    assert 0.05 <= tip.suggested <= 0.052 and tip.setting == "QueryConfig.object_eps_m"
    assert f"{tip.suggested * 100:.1f} cm" in sel.reason
    fixed = SceneQuery(scene, enc, applied(scene, enc, cfg, sel)).object("mug")
    assert len(fixed) == tip.keeps == 12  # at 5 neighbours the 4 corners stay noise
    # Just below the suggestion nothing clusters: it is the least such radius (1 mm steps).
    less = SceneQuery(scene, enc, replace(cfg, object_eps_m=tip.suggested - 0.002))
    assert less.object("mug").empty


def test_part_floor_names_the_part_setting_and_an_empty_object_passes_its_tip_on() -> None:
    cos = np.linspace(0.30, 0.45, 30)  # below the part floor 0.5
    scene, enc = weak_mug_scene(cos)
    q = SceneQuery(scene, enc)
    blob = torch.arange(len(scene) - 30, len(scene))
    within = Selection(blob, torch.ones(30), text="mug")
    part = q.part("mug", within)
    assert part.empty and part.level == "part" and part.info["stage"] == "similarity floor"
    tip = part.info["suggestion"]
    assert tip.setting == "QueryConfig.part_min_similarity" and tip.current == 0.5
    cfg = applied(scene, enc, q.config, part)
    assert not SceneQuery(scene, enc, cfg).part("mug", within).empty
    obj = q.object("mug")  # below the object floor too
    nested = q.part("handle", obj)
    assert nested.info["stage"] == "object"
    assert nested.info["suggestion"] == obj.info["suggestion"] is not None


def test_query_json_prints_the_stage_and_the_suggestion(tmp_path, capsys, monkeypatch) -> None:
    import json

    import splat.query
    from app.cli import main
    from splat.ply import save_scene

    scene, enc = weak_mug_scene(np.linspace(0.40, 0.60, 40))
    save_scene(scene, tmp_path / "s")
    monkeypatch.setattr(splat.query, "scene_text_encoder", lambda _scene: enc)
    assert main(["query", str(tmp_path / "s"), "--object", "mug", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["object"]["count"] == 0 and out["object"]["stage"] == "similarity floor"
    tip = out["object"]["suggestion"]
    assert tip["setting"] == "QueryConfig.min_similarity" and tip["suggested"] == 0.55
    assert "lower the floor to 0.55" in out["reason"]
    args = ["query", str(tmp_path / "s"), "--object", "mug", "--json"]
    assert main([*args, "--min-similarity", str(tip["suggested"])]) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0 < out["object"]["count"] <= tip["keeps"] and "stage" not in out["object"]
