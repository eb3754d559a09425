"""The scene's object list: filled from picks, proposals and ground truth; saved and
loaded with the scene; a bad list file is a clear error naming it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from splat.ply import load_scene, save_scene
from splat.scene import GaussianScene
from splat.scene_folder import OBJECTS_NAME
from splat.scene_objects import SceneObject, listed, truth_objects


def _scene(n: int = 200) -> GaussianScene:
    rng = np.random.default_rng(0)
    return GaussianScene(torch.tensor(rng.uniform(-0.2, 0.2, (n, 3)), dtype=torch.float32))


def _listed_scene() -> GaussianScene:
    scene = _scene()
    objs = listed((), np.arange(10, 40), "mug", scene.means, now_s=100.0)
    objs = listed(objs, torch.arange(50, 70), "mug", scene.means, now_s=101.0)
    objs = listed(objs, np.arange(80, 90), "", scene.means, "proposal", now_s=102.0)
    moved = np.eye(4)
    moved[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    moved[:3, 3] = (0.1, 0.2, 0.0)
    pan = SceneObject("pan-1", "pan", np.arange(100, 130), moved, None, "moved")
    scene.objects = (*objs[:2], pan)
    return scene


def test_picks_are_listed_once_each_with_a_pose_at_their_centroid() -> None:
    scene = _scene()
    means = scene.means.numpy()
    a = listed((), np.arange(10, 40), "mug", scene.means, now_s=5.0)
    b = listed(a, np.arange(50, 70), " mug ", scene.means, now_s=6.0)
    assert [o.id for o in b] == ["mug-1", "mug-2"] and b[1].words == "mug"
    assert np.allclose(b[0].T_world_obj[:3, 3], means[10:40].mean(0))
    assert np.allclose(b[0].T_world_obj[:3, :3], np.eye(3))
    # The same mug picked again (a few Gaussians more) updates its entry, keeps its id.
    c = listed(b, np.arange(10, 44), "cup", scene.means, now_s=7.0)
    assert [o.id for o in c] == ["mug-1", "mug-2"]
    assert c[0].words == "cup" and len(c[0]) == 34 and c[0].verified_s == 7.0
    assert c[1] is b[1]
    p = listed(c, np.arange(100, 120), "", scene.means, "proposal")
    assert p[-1].id == "object-1" and p[-1].source == "proposal"
    with pytest.raises(ValueError, match="read-only"):
        p[0].indices[0] = 3  # a value: its arrays cannot be edited in place
    with pytest.raises(ValueError, match="status"):
        SceneObject("x", "x", np.arange(3), np.eye(4), None, "vanished")
    with pytest.raises(ValueError, match="at least one Gaussian"):
        listed(p, np.zeros(0, int), "mug", scene.means)


def test_ground_truth_lists_the_objects_not_the_setting() -> None:
    scene = _scene()
    ids = np.full(len(scene), -1, np.int16)
    ids[:50], ids[50:90], ids[90:120] = 0, 1, 3  # table, mug, robot; "pan" labels nothing
    objs = truth_objects(("table", "mug", "pan", "robot"), ids, scene.means, now_s=1.0)
    assert [(o.id, o.words, o.source, len(o)) for o in objs] == [("mug-1", "mug", "truth", 40)]


def test_the_list_survives_save_and_load(tmp_path) -> None:
    scene = _listed_scene()
    save_scene(scene, tmp_path / "s")
    assert (tmp_path / "s" / OBJECTS_NAME).is_file()
    back = load_scene(tmp_path / "s").objects
    assert len(back) == len(scene.objects) == 3
    for a, b in zip(scene.objects, back, strict=True):
        assert (a.id, a.words, a.status, a.source, a.verified_s) == (
            b.id,
            b.words,
            b.status,
            b.source,
            b.verified_s,
        )
        assert np.array_equal(a.indices, b.indices)
        assert np.array_equal(a.T_world_obj, b.T_world_obj)  # float64 through JSON: exact
    # clone() and to() keep the list; a subset's Gaussians are others, so it has none.
    assert scene.clone().objects == scene.objects and scene.to("cpu").objects == scene.objects
    assert scene.subset(torch.arange(10)).objects == ()
    # Saved again without a list, the folder holds no list file (nothing stale left).
    scene.objects = ()
    save_scene(scene, tmp_path / "s")
    assert not (tmp_path / "s" / OBJECTS_NAME).exists()
    assert load_scene(tmp_path / "s").objects == ()


def test_a_folder_written_before_lists_existed_loads_with_an_empty_list(tmp_path) -> None:
    save_scene(_scene(), tmp_path / "old")  # no objects: no objects.json, as before
    assert not (tmp_path / "old" / OBJECTS_NAME).exists()
    assert load_scene(tmp_path / "old").objects == ()


def _edit(doc: dict, how: str) -> dict:
    o = doc["objects"][0]
    if how == "not json":
        return None
    edits = {
        "format": lambda: doc.update(format="pickle"),
        "version": lambda: doc.update(version=9),
        "gaussians": lambda: doc.update(gaussians=5),
        "objects": lambda: doc.update(objects={"a": 1}),
        "index range": lambda: o.update(indices=[0, 999]),
        "index type": lambda: o.update(indices=[0, 1.5]),
        "pose": lambda: o.update(T_world_obj=[[1, 0, 0], [0, 1, 0]]),
        "pose nan": lambda: o["T_world_obj"][0].__setitem__(0, float("nan")),
        "status": lambda: o.update(status="vanished"),
        "missing": lambda: o.pop("words"),
        "duplicate id": lambda: doc["objects"][1].update(id=o["id"]),
        "verified": lambda: o.update(verified_s="yesterday"),
    }
    edits[how]()
    return doc


@pytest.mark.parametrize(
    ("how", "says"),
    [
        ("not json", "not valid JSON"),
        ("format", "format 'pickle'"),
        ("version", "version 9"),
        ("gaussians", "written for 5 Gaussians but the scene has 200"),
        ("objects", "objects must be a list"),
        ("index range", r"objects\[0\]: an index is outside 0..199"),
        ("index type", r"objects\[0\]: indices must be a list of integers"),
        ("pose", "T_world_obj must be 4 rows of 4 finite numbers"),
        ("pose nan", "T_world_obj must be 4 rows of 4 finite numbers"),
        ("status", "status 'vanished'"),
        ("missing", r"missing \['words'\]"),
        ("duplicate id", "listed twice"),
        ("verified", "verified_s must be a number or null"),
    ],
)
def test_a_bad_list_file_is_an_error_naming_it(tmp_path, how, says) -> None:
    save_scene(_listed_scene(), tmp_path / "s")
    path = tmp_path / "s" / OBJECTS_NAME
    doc = _edit(json.loads(path.read_text()), how)
    path.write_text("{not json" if doc is None else json.dumps(doc))
    with pytest.raises(ValueError, match=says) as e:
        load_scene(tmp_path / "s")
    assert str(path) in str(e.value)


def test_a_stale_list_is_refused_before_anything_is_written(tmp_path) -> None:
    scene = _listed_scene()
    save_scene(scene, tmp_path / "s")
    small = scene.subset(torch.arange(100))
    small.objects = scene.objects  # indices up to 129 on 100 Gaussians
    with pytest.raises(ValueError, match="object pan-1 names Gaussian 129 but the scene has 100"):
        save_scene(small, tmp_path / "s")
    assert len(load_scene(tmp_path / "s")) == 200  # the saved scene is as it was
