"""The engine's query verb with several instances of one word: it lists them and chooses
none, ``instance=K`` chooses one (and lists it as an object of the scene), a bad K is an
error naming K and the count."""

from __future__ import annotations

import numpy as np
import pytest

from splat.query import QueryError, SceneQuery
from tests.app.test_engine import _engine
from tests.splat.feature_fakes import TableTextEncoder
from tests.splat.test_query import WORDS
from tests.splat.test_query_instances import two_mug_scene


def test_the_query_verb_passes_the_instance_and_says_when_to_choose() -> None:
    enc = TableTextEncoder(WORDS)
    scene, seg, _ = two_mug_scene(enc.encode, enc.dim)
    with _engine() as eng:
        eng.scene = scene
        eng._query_engine = SceneQuery(scene, enc, eng.config.query)
        heard = []
        eng.add_listener(lambda ev: heard.append(ev) if ev.kind == "selection" else None)
        qr = eng.query("mug", "handle")
        assert qr.object.ambiguous and qr.part.empty
        assert qr.reason == "2 instances of 'mug': choose one"
        assert heard[-1].message == "2 instances of 'mug': choose one"
        assert eng.state().status == "query: 2 instances of 'mug': choose one"
        s = eng.state().query
        assert s["object_count"] == 0 and s["instance"] is None and len(s["instances"]) == 2
        assert scene.objects == ()  # nothing picked, nothing listed

        listed = qr.object.instances
        qr = eng.query("mug", "handle", instance=1)
        assert np.array_equal(qr.object.indices, listed[1].indices)
        assert not qr.part.empty and set(qr.part.indices.tolist()) <= set(
            listed[1].indices.tolist()
        )
        assert eng.state().status.startswith(f"selected {len(listed[1])} Gaussians of 'mug'")
        assert "(instance 1 of 2)" in eng.state().status
        # The picked mug is an object of the scene now; the other one joins when picked.
        assert [(o.id, o.words, len(o)) for o in scene.objects] == [
            ("mug-1", "mug", len(listed[1]))
        ]
        eng.query("mug", instance=0)
        eng.query("mug", instance=1)  # the same mug again: its entry, not a third one
        assert [o.id for o in scene.objects] == ["mug-1", "mug-2"]
        mug_of = {o.id: set(seg[o.indices]) for o in scene.objects}
        assert mug_of["mug-1"] != mug_of["mug-2"] and all(len(v) == 1 for v in mug_of.values())

        with pytest.raises(QueryError, match=r"instance 2 of 'mug'.*found 2 instance\(s\)"):
            eng.query("mug", instance=2)
        assert "instance 2 of 'mug'" in (eng.state().error or "")


def test_the_ui_draws_each_instance_and_passes_the_chosen_one() -> None:
    from app.ui import OperatorUI, UIConfig
    from app.viewer import make_server

    enc = TableTextEncoder(WORDS)
    scene, _, _ = two_mug_scene(enc.encode, enc.dim)
    server = make_server("127.0.0.1", 0)
    eng = _engine()
    try:
        eng.scene = scene
        eng._query_engine = SceneQuery(scene, enc, eng.config.query)
        ui = OperatorUI(server, eng, UIConfig())
        qr = eng.query("mug")
        ui._draw_selection(qr)
        md = ui.selection_md.content
        assert "2 instances of 'mug': choose one" in md
        assert "- instance 0:" in md and "- instance 1:" in md
        assert len(ui._selection_nodes) == 4  # a cloud and a label per instance
        # (The Instance field is one of the query's fields: tests/app/test_ui_query.py.)
        ui.close()
    finally:
        eng.close()
        server.stop()


def test_an_accepted_proposal_joins_the_object_list() -> None:
    from splat.proposals import propose_objects

    enc = TableTextEncoder(WORDS)
    scene, seg, _ = two_mug_scene(enc.encode, enc.dim)
    with _engine() as eng:
        eng.scene = scene
        eng.proposals = propose_objects(scene)
        assert len(eng.proposals) == 3  # two mugs and the pan stand on the table
        eng.submit("select_proposal", index=0).result()
        eng.submit("select_proposal", index=0).result()  # accepted twice: listed once
        (obj,) = scene.objects
        assert obj.source == "proposal" and obj.id == "object-1"
        assert np.array_equal(obj.indices, np.sort(eng.proposals[0].indices.numpy()))
        assert len(set(seg[obj.indices])) == 1  # one object's Gaussians
