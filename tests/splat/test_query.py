"""Object / part queries, proposals, PCA colouring and the query CLI on tiny scenes."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from app.cli import main
from splat.features.distill import FeatureDecoder, decoder_kwargs
from splat.ground_truth import GroundTruth, scene_ground_truth, selection_iou
from splat.ply import save_scene
from splat.proposals import ProposalConfig, propose_objects
from splat.query import (
    MIN_SIMILARITY,
    QueryConfig,
    QueryError,
    SceneQuery,
    head_cosines,
)
from splat.scene import GaussianScene
from tests.splat.feature_fakes import TableTextEncoder

WORDS = ["mug", "pan", "table", "handle", "body", "object", "things", "head", "giraffe"]


def blob(center, n, rng, r=0.02) -> np.ndarray:
    return np.asarray(center) + rng.normal(0, r / 2, (n, 3))


def passthrough_decoder(dim: int) -> FeatureDecoder:
    """A decoder whose object and part heads both return the latent itself
    (trunk [I; -I], ReLU, heads [I, -I]), so a test can dictate decoded features."""
    dec = FeatureDecoder(dim, dim, hidden=2 * dim)
    eye = torch.eye(dim)
    with torch.no_grad():
        dec.trunk.weight.copy_(torch.cat([eye, -eye]))
        dec.trunk.bias.zero_()
        for h in (dec.object_head, dec.part_head):
            h.weight.copy_(torch.cat([eye, -eye], 1))
            h.bias.zero_()
    return dec


def toy_scene(encode, dim: int, seed: int = 0):
    """A table plane with a mug (body + handle) and a pan on it. Object latents are the
    object words; the part head sees the same latents, so part words are added on top
    (orthogonal words: the part head still ranks them)."""
    rng = np.random.default_rng(seed)
    table = np.c_[rng.uniform(-0.3, 0.3, (1500, 2)), np.zeros(1500)]
    mug_body = blob([0.0, 0.0, 0.05], 250, rng)
    mug_handle = blob([0.04, 0.0, 0.05], 60, rng, r=0.01)
    pan = blob([0.2, 0.1, 0.03], 250, rng)
    outlier = np.array([[0.25, -0.25, 0.2]])  # far from everything, labelled mug
    pts = np.concatenate([table, mug_body, mug_handle, pan, outlier])
    seg = np.repeat([0, 1, 2, 3, 4], [len(table), len(mug_body), len(mug_handle), len(pan), 1])
    words = {
        0: ("table", "table"),
        1: ("mug", "body"),
        2: ("mug", "handle"),
        3: ("pan", "head"),
        4: ("mug", "body"),
    }
    lat = torch.zeros(len(pts), dim)
    for k, (o, p) in words.items():
        lat[seg == k] = encode([o])[0] + encode([p])[0]
    return passthrough_scene(pts, lat), seg


def passthrough_scene(pts: np.ndarray, lat: torch.Tensor) -> GaussianScene:
    """Opaque Gaussians at ``pts [N,3]`` whose decoded features are ``lat [N,D]`` as given."""
    scene = GaussianScene(
        torch.tensor(pts, dtype=torch.float32),
        latents=lat,
        opacity_logits=torch.full((len(pts),), 3.0),
    )
    dec = passthrough_decoder(lat.shape[1])
    scene.set_decoder(dec, **decoder_kwargs(dec))
    return scene


@pytest.fixture()
def toy():
    enc = TableTextEncoder(WORDS)
    scene, seg = toy_scene(enc.encode, enc.dim)
    return scene, seg, enc


def test_head_cosines_match_full_decode() -> None:
    torch.manual_seed(0)
    dec = FeatureDecoder(6, 10, hidden=12)
    z = torch.randn(50, 6)
    t = torch.nn.functional.normalize(torch.randn(3, 10), dim=-1)
    obj, _ = dec(z)
    want = torch.nn.functional.normalize(obj, dim=-1) @ t.T
    assert torch.allclose(head_cosines(dec, z, t, "object", chunk=7), want, atol=1e-5)


def test_object_and_part_query_select_the_right_gaussians(toy) -> None:
    scene, seg, enc = toy
    before = {k: v.clone() for k, v in scene.params().items()}
    dec_before = {k: v.clone() for k, v in scene.decoder.state_dict().items()}
    q = SceneQuery(scene, enc, QueryConfig(temperature=0.1))
    mug = q.object("mug")
    assert mug.reason is None and mug.level == "object"
    got = set(mug.indices.tolist())
    want = set(np.nonzero((seg == 1) | (seg == 2))[0].tolist())
    assert len(got & want) / len(got | want) > 0.95  # DBSCAN drops the far-away outlier
    assert int(np.nonzero(seg == 4)[0][0]) not in got
    handle = q.part("handle", mug)
    hset = set(handle.indices.tolist())
    assert hset <= got  # restricted to the object
    want_h = set(np.nonzero(seg == 2)[0].tolist())
    assert len(hset & want_h) / len(hset | want_h) > 0.9
    # The query never mutates the scene.
    for k, v in scene.params().items():
        assert torch.equal(v, before[k]), k
    for k, v in scene.decoder.state_dict().items():
        assert torch.equal(v, dec_before[k])


def test_part_query_is_restricted_to_the_object(toy) -> None:
    scene, seg, enc = toy
    q = SceneQuery(scene, enc, QueryConfig(temperature=0.1))
    # "head" is the pan's part: searching it inside the mug finds nothing there.
    head = q.part("head", q.object("mug"))
    assert head.empty and "head" in head.reason
    head_in_pan = q.part("head", q.object("pan"))
    assert set(head_in_pan.indices.tolist()) <= set(np.nonzero(seg == 3)[0].tolist())
    assert len(head_in_pan) > 200


def test_empty_results_and_bad_input_have_reasons(toy) -> None:
    scene, _, enc = toy
    q = SceneQuery(scene, enc)
    nothing = q.object("giraffe")  # orthogonal to every Gaussian: stopped by the floor
    assert nothing.empty and "giraffe" in nothing.reason and "floor" in nothing.reason
    no_floor = SceneQuery(scene, enc, QueryConfig(min_similarity=-1.0))
    nothing = no_floor.object("giraffe")  # ...and without one, by τ against the negatives
    assert nothing.empty and "giraffe" in nothing.reason and "τ" in nothing.reason
    part = q.part("handle", nothing)
    assert part.empty and "object selection is empty" in part.reason
    with pytest.raises(QueryError, match="empty object text"):
        q.object("   ")
    with pytest.raises(QueryError, match="empty part text"):
        q.part("", q.object("mug"))
    bare = GaussianScene(scene.means.clone())
    with pytest.raises(QueryError, match="without features"):
        SceneQuery(bare)
    with pytest.raises(QueryError, match="no feature decoder"):
        SceneQuery(bare, enc)
    wrong = scene.clone()
    wrong.latents = wrong.latents[:, :4].clone()
    with pytest.raises(QueryError, match="decoder/latent dimension mismatch"):
        SceneQuery(wrong, enc)
    with pytest.raises(QueryError, match="decoder/text dimension mismatch"):
        SceneQuery(scene, TableTextEncoder([*WORDS, "x"]))


def test_absent_word_is_stopped_by_the_similarity_floor(toy) -> None:
    scene, _, enc = toy
    # An unknown word is equally near every word (cosine ~0.47 to every Gaussian here) and
    # still beats "object" / "things" (cosine 0) in the softmax: without a floor it matches
    # the mug and the pan alike, two instances.
    loose = SceneQuery(scene, enc, QueryConfig(min_similarity=-1.0, part_min_similarity=-1.0))
    assert sum(map(len, loose.object("teapot").instances)) > 100
    q = SceneQuery(scene, enc)  # no features metadata: the sim-labels default floors
    assert q.floors == {"object": MIN_SIMILARITY["sim"][0], "part": MIN_SIMILARITY["sim"][1]}
    teapot = q.object("teapot")
    assert teapot.empty and teapot.level == "object"
    assert "not in the scene" in teapot.reason and "floor" in teapot.reason
    assert teapot.info["similarity"] < q.floors["object"]
    mug = q.object("mug")  # a present word still selects (cosine ~0.71 on the mug)
    assert not mug.empty and mug.info["similarity"] >= q.floors["object"]
    # Every mug Gaussian clears the floor here, so the selection is the floor-free one.
    assert torch.equal(mug.indices, loose.object("mug").indices)
    wheel = q.part("teapot", mug)
    assert wheel.empty and "not in the scene" in wheel.reason and wheel.level == "part"
    assert not q.part("handle", mug).empty
    # The floor is the config's when given, else the scene's feature backend's.
    strict = SceneQuery(scene, enc, QueryConfig(min_similarity=0.9))
    assert strict.object("mug").empty
    clip = scene.clone()
    clip.metadata["features"] = {"backend": "maskclip"}
    assert SceneQuery(clip, enc).floors["object"] == MIN_SIMILARITY["maskclip"][0]
    with pytest.raises(ValueError, match="QueryConfig"):
        QueryConfig(min_similarity=1.5)


def test_user_negatives_suppress(toy) -> None:
    scene, _, enc = toy
    q = SceneQuery(scene, enc, QueryConfig(temperature=0.1))
    assert len(q.object("mug")) > 0
    assert q.object("mug", negatives=["mug"]).empty  # the positive is its own negative


def test_geometric_proposals_two_blobs_on_a_plane() -> None:
    rng = np.random.default_rng(1)
    table = np.c_[rng.uniform(-0.4, 0.4, (3000, 2)), np.full(3000, 0.7)]
    a = blob([0.0, 0.0, 0.75], 300, rng, r=0.04)
    b = blob([0.25, 0.2, 0.74], 150, rng, r=0.03)
    pts = torch.tensor(np.concatenate([table, a, b]), dtype=torch.float32)
    scene = GaussianScene(pts, opacity_logits=torch.full((len(pts),), 2.0))
    before = scene.means.clone()
    props = propose_objects(scene, ProposalConfig(min_height_m=0.015))
    assert len(props) == 2 and len(props[0]) >= len(props[1])
    ia, ib = set(range(3000, 3300)), set(range(3300, 3450))
    for sel, want in zip(props, (ia, ib)):
        got = set(sel.indices.tolist())
        assert len(got & want) / len(want) > 0.7 and got <= ia | ib | set(range(3000))
        assert len(got - want) < 0.05 * len(want)
    assert torch.equal(scene.means, before)


def test_proposals_leave_out_what_stands_beside_the_table() -> None:
    # A real frame's robot base is a plate 4 cm above the table, beside its edge, with an
    # object leaning on it (GraspNet example): the plate is no object, the box is.
    rng = np.random.default_rng(2)
    table = np.c_[rng.uniform(-0.4, 0.4, (3000, 2)), np.zeros(3000)]
    plate = np.c_[rng.uniform([0.41, -0.2], [0.6, 0.2], (1500, 2)), np.full(1500, 0.04)]
    box = blob([0.34, 0.0, 0.06], 300, rng, r=0.05)
    pts = torch.tensor(np.concatenate([table, plate, box]), dtype=torch.float32)
    scene = GaussianScene(pts, opacity_logits=torch.full((len(pts),), 2.0))
    (prop,) = propose_objects(scene)
    got = set(prop.indices.tolist())
    assert got <= set(range(4500, 4800)) and len(got) > 0.7 * 300
    # Counting everything above the plane, the plate is proposed too.
    everything = propose_objects(scene, ProposalConfig(over_table_only=False))
    assert any(len(set(p.indices.tolist()) & set(range(3000, 4500))) > 1000 for p in everything)


def test_ground_truth_round_trip_and_iou(toy) -> None:
    scene, seg, _ = toy
    gt = GroundTruth(
        ("table", "mug", "pan"),
        ("table/top", "mug/body", "mug/handle", "pan/head"),
        np.array([0, 1, 1, 2, 1], np.int16)[seg],
        np.array([0, 1, 2, 3, 1], np.int16)[seg],
    )
    scene.metadata["gt_labels"] = gt.to_metadata()
    back = scene_ground_truth(scene)
    assert np.array_equal(back.object_ids, gt.object_ids)
    assert scene_ground_truth(scene.subset(torch.arange(10))) is None  # stale after a subset
    from splat.query import Selection

    sel = Selection(torch.tensor(np.nonzero(seg == 2)[0]), torch.ones(int((seg == 2).sum())))
    assert selection_iou(sel, back.part_mask("mug/handle"), back.known) == 1.0
    # Nothing selected and nothing true: not a perfect score, no score; a selection where
    # nothing is true scores 0.
    nothing = np.zeros(len(seg), dtype=bool)
    assert selection_iou(Selection.nothing("none", "x", "object"), nothing, back.known) is None
    assert selection_iou(sel, nothing, back.known) == 0.0


@pytest.mark.slow
def test_cli_query_json_on_a_tiny_scene(tmp_path, capsys) -> None:
    from splat.features import features_metadata
    from splat.features.sim_labels import SimLabelFeatures
    from splat.features.text_minilm import cached_minilm

    enc = cached_minilm()
    scene, seg = toy_scene(enc.encode, enc.dim)
    scene.metadata["features"] = features_metadata(SimLabelFeatures(encoder=enc))
    gt = GroundTruth(
        ("table", "mug", "pan"),
        ("table/top", "mug/body", "mug/handle", "pan/head"),
        np.array([0, 1, 1, 2, 1], np.int16)[seg],
        np.array([0, 1, 2, 3, 1], np.int16)[seg],
    )
    scene.metadata["gt_labels"] = gt.to_metadata()
    save_scene(scene, tmp_path / "s")
    assert (
        main(["query", str(tmp_path / "s"), "--object", "mug", "--part", "handle", "--json"]) == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out["object"]["count"] > 250 and out["object"]["iou"] > 0.9
    assert 0 < out["part"]["count"] <= out["object"]["count"] and out["part"]["iou"] > 0.8
    assert out["object"]["seconds"] >= 0 and "reason" not in out  # speed: the query bench
    assert main(["query", str(tmp_path / "s"), "--object", "zebra crossing", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["object"]["count"] == 0 and "zebra crossing" in out["reason"]
    # The similarity floor from the command line (mug's cluster sits near cosine 0.85).
    args = ["query", str(tmp_path / "s"), "--object", "mug", "--min-similarity", "0.99"]
    assert main([*args, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["object"]["count"] == 0 and "not in the scene" in out["reason"]
    assert 0.5 < out["object"]["similarity"] < 0.99
    # A scene without features: a clear error, exit status 1.
    bare = GaussianScene(scene.means.clone())
    save_scene(bare, tmp_path / "bare")
    assert main(["query", str(tmp_path / "bare"), "--object", "mug"]) == 1
    assert "without features" in capsys.readouterr().err
    assert main(["query", str(tmp_path / "bare"), "--json"]) == 0  # proposals still work
    assert "proposals" in json.loads(capsys.readouterr().out)


def test_a_thin_part_is_not_dropped_whole_by_the_density_filter() -> None:
    """A handle two Gaussians across (a ribbon at 4 mm spacing) has ~12 neighbours within
    eps, below a surface-fitted min_samples of 16; the part must still be found."""
    enc = TableTextEncoder(WORDS)
    scene, seg = toy_scene(enc.encode, enc.dim)
    handle = np.nonzero(seg == 2)[0][:48]
    rest = np.nonzero(seg == 2)[0][48:]
    means = scene.means.detach().clone()
    y = (np.arange(24) - 11.5) * 0.004
    ribbon = np.concatenate([np.c_[np.full(24, x), y, np.full(24, 0.05)] for x in (0.02, 0.024)])
    means[handle] = torch.tensor(ribbon, dtype=torch.float32)
    means[rest] = torch.tensor([0.0, 0.0, 0.05])  # the other handle Gaussians join the body
    scene.means.data.copy_(means)
    lat = scene.latents.detach().clone()
    lat[rest] = lat[np.nonzero(seg == 1)[0][0]].clone()
    scene.latents.data.copy_(lat)
    cfg = QueryConfig(part_eps_m=0.012, part_min_samples=16, eps_spacing=0.0)
    q = SceneQuery(scene, enc, cfg)
    part = q.part("handle", q.object("mug"))
    assert not part.empty, part.reason
    picked = set(part.indices.tolist())
    assert len(picked & set(handle.tolist())) >= 0.8 * len(handle)
    assert picked <= set(handle.tolist())


def test_warm_up_runs_the_clustering_even_when_its_query_finds_nothing(toy, monkeypatch) -> None:
    import splat.query as sq

    scene, _, enc = toy
    calls = []
    real = sq.dbscan_labels
    monkeypatch.setattr(sq, "dbscan_labels", lambda *a, **k: calls.append(1) or real(*a, **k))
    q = SceneQuery(scene, enc)
    assert len(q.object("object")) == 0  # the warm-up's own query stops before DBSCAN here
    calls.clear()
    q.warm_up()
    assert calls  # so the first DBSCAN (scikit-learn's import) is not the operator's query


def test_the_kept_cluster_is_the_most_similar_one_not_the_largest() -> None:
    """A large cluster just above the floor (the robot's arm in two bench arrangements) must
    not win over the object, which is smaller but far more similar."""
    enc = TableTextEncoder(WORDS)
    scene, seg = toy_scene(enc.encode, enc.dim)
    rng = np.random.default_rng(3)
    arm = blob([-0.2, -0.2, 0.15], 600, rng, r=0.04)
    mug, giraffe, body = (enc.encode([w])[0] for w in ("mug", "giraffe", "body"))
    lat = scene.latents.detach().clone()
    mug_rows = np.nonzero((seg == 1) | (seg == 2))[0]
    lat[mug_rows] = mug + 0.3 * body  # cosine ~0.96 to "mug"
    arm_lat = (0.68 * mug + 0.733 * giraffe).expand(len(arm), -1)  # cosine 0.68
    big = GaussianScene(
        torch.cat([scene.means.detach(), torch.tensor(arm, dtype=torch.float32)]),
        latents=torch.cat([lat, arm_lat]),
        opacity_logits=torch.full((len(seg) + len(arm),), 3.0),
    )
    big.set_decoder(scene.decoder, **decoder_kwargs(scene.decoder))
    arm_rows = set(range(len(seg), len(seg) + len(arm)))
    cfg = QueryConfig(min_similarity=0.65, eps_spacing=0.0)
    picked = set(SceneQuery(big, enc, cfg).object("mug").indices.tolist())
    assert len(picked & set(mug_rows.tolist())) >= 0.9 * len(mug_rows) and not picked & arm_rows
    largest = QueryConfig(min_similarity=0.65, eps_spacing=0.0, keep="largest")
    by_size = set(SceneQuery(big, enc, largest).object("mug", instance=0).indices.tolist())
    assert len(by_size) > 0.9 * len(arm_rows) and by_size <= arm_rows  # the released rule
    with pytest.raises(ValueError, match="keep"):
        QueryConfig(keep="best")


def test_dbscan_keep_modes() -> None:
    from splat.query import dbscan_keep

    rng = np.random.default_rng(0)
    pts = np.concatenate([blob([0, 0, 0], 100, rng), blob([1, 0, 0], 30, rng)])
    w = np.r_[np.full(100, 0.05), np.full(30, 0.3)]  # mass 5 against 9
    small = np.arange(130) >= 100
    assert np.array_equal(dbscan_keep(pts, 0.05, 5, "similar", w), small)
    assert np.array_equal(dbscan_keep(pts, 0.05, 5, "largest"), ~small)
    assert dbscan_keep(pts, 0.05, 5, "all").all()
    assert np.array_equal(dbscan_keep(pts, 0.05, 5, "similar", np.ones(130)), ~small)  # = size
    with pytest.raises(ValueError, match="one weight per point"):
        dbscan_keep(pts, 0.05, 5, "similar")
    with pytest.raises(ValueError, match="keep must be"):
        dbscan_keep(pts, 0.05, 5, "best")


def test_a_selection_carries_the_histogram_its_threshold_counts_from(toy) -> None:
    from splat.query import SCORE_BINS, above_threshold

    scene, _seg, enc = toy
    cfg = QueryConfig(temperature=0.1)
    q = SceneQuery(scene, enc, cfg)
    mug = q.object("mug")
    hist = mug.info["histogram"]
    assert len(hist) == SCORE_BINS and sum(hist) > 0
    # At the threshold the query ran with, the count is the Gaussians it kept before
    # clustering; a stricter threshold keeps no more.
    assert above_threshold(hist, cfg.object_threshold) == mug.info["above_threshold"]
    assert above_threshold(hist, 0.95) <= above_threshold(hist, cfg.object_threshold)
    assert above_threshold(hist, 0.0) == sum(hist)
    # Recomputed at another threshold, the query keeps what the histogram said it would.
    again = SceneQuery(scene, enc, replace(cfg, object_threshold=0.8)).object("mug")
    if again.reason is None:
        assert again.info["above_threshold"] == above_threshold(hist, 0.8)
