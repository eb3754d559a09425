"""Scene and build folders are data and are written safely: a file names no code, every bad
input is a clear error naming the file, and a write never loses a folder (issue 20)."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest
import torch

import robot_io.files
import splat.ply as ply_mod
from robot_io.files import MARKER_NAME, read_bounded
from splat.build import check_build_out, read_build_report, write_build
from splat.features.distill import FeatureDecoder, decoder_kwargs
from splat.ply import load_scene, save_scene
from splat.scene import GaussianScene

DEAD_PID = 999_999_999  # above any pid_max: no such process


def _scene(n: int = 4, d: int = 2, decoder: bool = False, seed: int = 0) -> GaussianScene:
    g = torch.Generator().manual_seed(seed)
    s = GaussianScene(
        means=torch.randn(n, 3, generator=g),
        quats=torch.randn(n, 4, generator=g),
        latents=torch.randn(n, d, generator=g),
        metadata={"seed": seed},
    )
    if decoder:
        dec = FeatureDecoder(d, 3, hidden=4)
        s.set_decoder(dec, **decoder_kwargs(dec))
    return s


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _siblings(folder: Path) -> list[str]:
    """Hidden temporary / old folders left beside ``folder``."""
    return sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}."))


def _edit_json(path: Path, fn) -> None:
    path.write_text(json.dumps(fn(json.loads(path.read_text()))))


def _raises_naming(exc: type[Exception], path: Path, match: str, fn, *args):
    with pytest.raises(exc, match=match) as e:
        fn(*args)
    assert str(path) in str(e.value), str(e.value)


# --- 1. a scene file names no code --------------------------------------------------------
@pytest.mark.parametrize(
    "cls", ["os:system", "subprocess:run", "torch.nn:Linear", "splat.features.distill:HEADS"]
)
def test_decoder_class_outside_the_registry_is_refused(tmp_path: Path, cls: str) -> None:
    folder = tmp_path / "s"
    save_scene(_scene(decoder=True), folder)
    marker = tmp_path / "pwned"
    _edit_json(
        folder / "scene.json",
        lambda m: {**m, "decoder": {"class": cls, "kwargs": {"command": f"touch {marker}"}}},
    )
    _raises_naming(
        ValueError,
        folder / "scene.json",
        rf"decoder\.class '{cls}' is not a known decoder \(known: ",
        load_scene,
        folder,
    )
    assert not marker.exists()


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        ({"evil": 1}, r"decoder\.kwargs \['evil'\] not accepted"),
        ({"latent_dim": "2"}, r"decoder\.kwargs\.latent_dim must be int, got str"),
        ({"latent_dim": 2.0}, r"decoder\.kwargs\.latent_dim must be int, got float"),
        ({"latent_dim": True}, r"decoder\.kwargs\.latent_dim must be int, got bool"),
        ({"out_dim": 10**9}, r"decoder\.kwargs\.out_dim = 1000000000 is out of range"),
        ({"hidden": 0}, r"decoder\.kwargs\.hidden = 0 is out of range"),
        ({"part": 1}, r"decoder\.kwargs\.part must be bool"),
        ({"latent_dim": None}, r"decoder\.kwargs\.latent_dim must be int, got null"),
        ({"latent_dim": 3}, r"latent_dim = 3 but the scene has 2 latents"),
    ],
)
def test_decoder_kwargs_are_checked(tmp_path: Path, edit: dict, match: str) -> None:
    save_scene(_scene(decoder=True), tmp_path / "s")
    _edit_json(
        tmp_path / "s" / "scene.json",
        lambda m: {**m, "decoder": {**m["decoder"], "kwargs": {**m["decoder"]["kwargs"], **edit}}},
    )
    _raises_naming(ValueError, tmp_path / "s" / "scene.json", match, load_scene, tmp_path / "s")


@pytest.mark.parametrize(
    ("decoder", "match"),
    [
        ("yes", r"decoder must be an object or null, got str"),
        ([1], r"decoder must be an object or null, got list"),
        ({"class": "feature_decoder", "kwargs": [2, 3]}, r"decoder\.kwargs must be an object"),
        ({"class": "feature_decoder", "kwargs": {"out_dim": 3}}, r"latent_dim is missing"),
        ({"class": None}, r"decoder\.class None is not a known decoder"),
        ({"class": "feature_decoder", "code": "x"}, r"unexpected field\(s\) \['code'\]"),
        ({"class": "feature_decoder", "file": "../x.pt"}, r"decoder\.file '\.\./x\.pt' must be"),
    ],
)
def test_decoder_config_shape_is_checked(tmp_path: Path, decoder, match: str) -> None:
    save_scene(_scene(decoder=True), tmp_path / "s")
    _edit_json(tmp_path / "s" / "scene.json", lambda m: {**m, "decoder": decoder})
    _raises_naming(ValueError, tmp_path / "s" / "scene.json", match, load_scene, tmp_path / "s")


def test_decoder_is_named_not_pathed_and_old_paths_load(tmp_path: Path) -> None:
    s = _scene(decoder=True)
    save_scene(s, tmp_path / "s")
    meta = json.loads((tmp_path / "s" / "scene.json").read_text())
    assert meta["decoder"]["class"] == "feature_decoder"  # a name, not a code path
    # Scenes saved before the registry name the class by its path: still loadable.
    old = "splat.features.distill:FeatureDecoder"
    _edit_json(
        tmp_path / "s" / "scene.json", lambda m: {**m, "decoder": {**m["decoder"], "class": old}}
    )
    r = load_scene(tmp_path / "s")
    assert isinstance(r.decoder, FeatureDecoder) and r.decoder_config == s.decoder_config
    assert torch.equal(r.decoder.trunk.weight, s.decoder.trunk.weight)


def test_bad_decoder_weights(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    save_scene(_scene(decoder=True), folder)
    weights = folder / "decoder.pt"
    weights.write_bytes(b"not a pickle")
    _raises_naming(ValueError, weights, "not a torch weights file", load_scene, folder)
    torch.save({"trunk.weight": torch.zeros(1)}, weights)
    _raises_naming(ValueError, weights, "do not fit", load_scene, folder)
    torch.save([1, 2], weights)
    _raises_naming(ValueError, weights, "not a state_dict", load_scene, folder)
    state = FeatureDecoder(2, 3, hidden=4).state_dict()
    state["trunk.bias"][0] = float("nan")
    torch.save(state, weights)
    _raises_naming(ValueError, weights, r"non-finite.*trunk\.bias", load_scene, folder)
    weights.unlink()
    _raises_naming(FileNotFoundError, weights, "no such file", load_scene, folder)


def test_save_refuses_a_decoder_it_could_not_load(tmp_path: Path) -> None:
    s = _scene()
    s.set_decoder(torch.nn.Linear(2, 3), in_features=2, out_features=3)
    with pytest.raises(ValueError, match=r"decoder\.class 'torch\.nn\.modules\.linear:Linear'"):
        save_scene(s, tmp_path / "s")
    s = _scene(decoder=True)
    s.decoder_config = {**s.decoder_config, "kwargs": {"latent_dim": 2, "out_dim": 5}}
    with pytest.raises(ValueError, match="do not rebuild the decoder"):
        save_scene(s, tmp_path / "s")
    assert not (tmp_path / "s").exists() and not _siblings(tmp_path / "s")


# --- 2. write_build replaces only its own folders -----------------------------------------
REPORT = {"gaussians": 4, "dataset": "data/plane"}


def test_report_folder_with_a_user_file_survives(tmp_path: Path) -> None:
    out = tmp_path / "b"
    out.mkdir()
    (out / "report.json").write_text("{}")
    (out / "thesis.tex").write_text("years of work")
    before = _snapshot(out)
    with pytest.raises(ValueError, match=rf"{out}.*no {MARKER_NAME} marker.*refusing"):
        write_build(out, _scene(), REPORT)
    assert _snapshot(out) == before and not _siblings(out)


def test_marked_build_with_a_user_file_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "b"
    write_build(out, _scene(), REPORT)
    (out / "notes.txt").write_text("mine")
    before = _snapshot(out)
    with pytest.raises(ValueError, match=r"files this program does not write \(notes\.txt\)"):
        write_build(out, _scene(seed=1), REPORT)
    assert _snapshot(out) == before


def test_marked_build_is_replaced(tmp_path: Path) -> None:
    out = tmp_path / "b"
    write_build(out, _scene(decoder=True), REPORT)
    assert json.loads((out / MARKER_NAME).read_text()) == {
        "format": "graspsplats-build",
        "version": 1,
    }
    write_build(out, _scene(seed=1), {**REPORT, "gaussians": 5})
    assert sorted(p.name for p in out.iterdir()) == [
        MARKER_NAME,
        "report.json",
        "scene.json",
        "scene.ply",
    ]  # the old decoder.pt is gone with the old folder
    assert load_scene(out).metadata == {"seed": 1}
    assert read_build_report(out)["gaussians"] == 5 and not _siblings(out)


def test_failed_second_rename_keeps_the_old_build(tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "b"
    write_build(out, _scene(), REPORT)
    before = _snapshot(out)
    real, calls = Path.rename, []

    def rename(self: Path, target):
        calls.append((self.name, Path(target).name))
        if len(calls) == 2:  # out -> .old-* worked; .tmp-* -> out fails
            raise OSError(28, "No space left on device")
        return real(self, target)

    monkeypatch.setattr(Path, "rename", rename)
    with pytest.raises(OSError, match="No space left"):
        write_build(out, _scene(seed=1), REPORT)
    monkeypatch.undo()
    assert calls[0][0] == "b" and calls[1][1] == "b"
    assert _snapshot(out) == before and load_scene(out).metadata == {"seed": 0}
    assert not _siblings(out)


def test_read_only_parent_is_refused(tmp_path: Path, monkeypatch) -> None:
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o555)
    real = os.access
    # Root ignores the mode bits, so the test also answers os.access as a user would get it.
    monkeypatch.setattr(os, "access", lambda p, m: False if Path(p) == parent else real(p, m))
    try:
        with pytest.raises(ValueError, match=rf"cannot write in {parent} \(permission denied\)"):
            check_build_out(parent / "b")
        with pytest.raises(ValueError, match="permission denied"):
            write_build(parent / "b", _scene(), REPORT)
    finally:
        parent.chmod(0o755)
    assert list(parent.iterdir()) == []


def test_permission_error_while_writing_is_a_value_error(tmp_path: Path, monkeypatch) -> None:
    real = Path.mkdir

    def mkdir(self: Path, *a, **k):
        if ".tmp-" in self.name:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, *a, **k)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    with pytest.raises(ValueError, match=rf"build: --out {tmp_path / 'b'}.*permission denied"):
        write_build(tmp_path / "b", _scene(), REPORT)


@pytest.mark.parametrize("case", ["file", "under-file", "deep-under-file", "foreign"])
def test_bad_out_is_refused(tmp_path: Path, case: str) -> None:
    (tmp_path / "f.txt").write_text("x")
    (tmp_path / "dir").mkdir()
    (tmp_path / "dir" / "x").write_text("x")
    out, match = {
        "file": (tmp_path / "f.txt", "exists and is not a folder"),
        "under-file": (tmp_path / "f.txt" / "b", r"is under .*f\.txt, which is a file"),
        "deep-under-file": (tmp_path / "f.txt" / "a" / "b", r"is under .*f\.txt, which is a"),
        "foreign": (tmp_path / "dir", "non-empty folder that this program did not write"),
    }[case]
    with pytest.raises(ValueError, match=match):
        check_build_out(out)
    with pytest.raises(ValueError, match=match):
        write_build(out, _scene(), REPORT)
    assert (tmp_path / "f.txt").read_text() == "x" and (tmp_path / "dir" / "x").exists()


def test_stale_temporary_folders_are_cleaned(tmp_path: Path) -> None:
    out = tmp_path / "b"
    write_build(out, _scene(), REPORT)
    marker = (out / MARKER_NAME).read_bytes()
    ours = tmp_path / f".b.tmp-{DEAD_PID}-0123abcd"  # a killed run's half-written folder
    ours.mkdir()
    (ours / MARKER_NAME).write_bytes(marker)
    (ours / "scene.ply").write_bytes(b"half")
    unmarked = tmp_path / f".b.tmp-{DEAD_PID}-89abcdef"  # same name pattern, not ours
    unmarked.mkdir()
    (unmarked / "keep.txt").write_text("x")
    live = tmp_path / f".b.tmp-{os.getppid()}-00000000"  # a live writer's: not touched
    live.mkdir()
    (live / MARKER_NAME).write_bytes(marker)
    write_build(out, _scene(seed=1), REPORT)
    assert not ours.exists() and (unmarked / "keep.txt").exists() and live.exists()
    assert _siblings(out) == sorted([unmarked.name, live.name])


def test_old_copy_of_a_killed_swap_is_restored(tmp_path: Path) -> None:
    # Killed between the two renames: out is gone, its last complete copy sits aside.
    out = tmp_path / "b"
    write_build(out, _scene(), REPORT)
    old = tmp_path / f".b.old-{DEAD_PID}-0123abcd"
    out.rename(old)
    write_build(out, _scene(seed=1), REPORT)
    assert load_scene(out).metadata == {"seed": 1} and not _siblings(out)


# --- 3. save_scene is a whole-folder swap -------------------------------------------------
@pytest.mark.parametrize("failing", ["scene.ply", "decoder.pt", "scene.json"])
def test_interrupted_save_keeps_the_old_scene(tmp_path: Path, monkeypatch, failing) -> None:
    folder = tmp_path / "s"
    save_scene(_scene(decoder=True), folder)
    before = _snapshot(folder)
    real = robot_io.files._write_file

    def write(path: Path, data: bytes) -> None:
        if path.name == failing:
            real(path, data[: len(data) // 2])  # half of it made it to disk
            raise OSError(28, "No space left on device")
        real(path, data)

    monkeypatch.setattr(robot_io.files, "_write_file", write)
    with pytest.raises(OSError, match="No space left"):
        save_scene(_scene(decoder=True, seed=1), folder)
    assert _snapshot(folder) == before and not _siblings(folder)
    assert load_scene(folder).metadata == {"seed": 0}


def test_save_refuses_folders_it_did_not_write(tmp_path: Path) -> None:
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "cat.jpg").write_bytes(b"\xff\xd8")
    with pytest.raises(ValueError, match="non-empty folder that this program did not write"):
        save_scene(_scene(), foreign)
    assert _snapshot(foreign) == {"cat.jpg": b"\xff\xd8"}
    build = tmp_path / "b"
    write_build(build, _scene(), REPORT)
    before = _snapshot(build)
    with pytest.raises(ValueError, match=r"is a graspsplats-build folder.*not a graspsplats-scene"):
        save_scene(_scene(seed=1), build)  # would lose its report.json
    assert _snapshot(build) == before


def test_save_replaces_scenes_and_empty_folders(tmp_path: Path) -> None:
    empty = tmp_path / "e"
    empty.mkdir()
    save_scene(_scene(), empty)
    assert load_scene(empty).metadata == {"seed": 0}
    # A scene saved before markers existed (scene files only, our format tag) is ours too.
    (empty / MARKER_NAME).unlink()
    save_scene(_scene(seed=1), empty)
    assert load_scene(empty).metadata == {"seed": 1} and not _siblings(empty)


# --- 4. malformed scene files are clear errors --------------------------------------------
def _json_case(text: str | bytes):
    def apply(folder: Path) -> None:
        p = folder / "scene.json"
        p.write_bytes(text if isinstance(text, bytes) else text.encode())

    return apply


def _meta_case(**fields):
    def apply(folder: Path) -> None:
        _edit_json(folder / "scene.json", lambda m: {**m, **fields})

    return apply


def _drop(key: str):
    def apply(folder: Path) -> None:
        _edit_json(folder / "scene.json", lambda m: {k: v for k, v in m.items() if k != key})

    return apply


JSON_CASES = {
    "list": (_json_case("[1]"), "top level must be a JSON object, got list"),
    "not-json": (_json_case("{nope"), "not valid JSON"),
    "not-utf8": (_json_case(b'{"a": "\xff"}'), "not UTF-8"),
    "deep": (_json_case("[" * 100_000), "nested too deeply|not valid JSON"),
    "format": (_meta_case(format="other"), "format 'other', expected"),
    "version-null": (_meta_case(version=None), "version must be an integer, got null"),
    "version-str": (_meta_case(version="1"), "version must be an integer, got str"),
    "version-bool": (_meta_case(version=True), "version must be an integer, got bool"),
    "version-zero": (_meta_case(version=0), "version = 0 must be >= 1"),
    "version-new": (_meta_case(version=2), "version 2 is newer"),
    "version-missing": (_drop("version"), "version is missing"),
    "metadata-list": (_meta_case(metadata=[1]), "metadata must be an object, got list"),
    "latent-str": (_meta_case(latent_dim="2"), "latent_dim must be an integer"),
    "latent-float": (_meta_case(latent_dim=2.5), "latent_dim must be an integer"),
    "gaussians-neg": (_meta_case(gaussians=-1), "gaussians = -1 must be >= 0"),
    "gaussians-wrong": (_meta_case(gaussians=5), "has 4 vertices but .*says 5"),
}


@pytest.mark.parametrize("case", sorted(JSON_CASES))
def test_malformed_scene_json(tmp_path: Path, case: str) -> None:
    folder = tmp_path / "s"
    save_scene(_scene(), folder)
    apply, match = JSON_CASES[case]
    apply(folder)
    path = folder / "scene.ply" if case == "gaussians-wrong" else folder / "scene.json"
    _raises_naming(ValueError, path, match, load_scene, folder)


PLY_CASES = {
    "bare-format": (b"format binary_little_endian 1.0\n", b"format\n", "'format <type>"),
    "no-prop-name": (b"property float rot_3\n", b"property float\n", "'property <type> <name>'"),
    "negative-count": (b"element vertex 4\n", b"element vertex -4\n", "<count >= 0>"),
    "float-count": (b"element vertex 4\n", b"element vertex 4.0\n", "<count >= 0>"),
    "word-count": (b"element vertex 4\n", b"element vertex four\n", "<count >= 0>"),
    "underscore-count": (b"element vertex 4\n", b"element vertex 0_4\n", "<count >= 0>"),
    "no-count": (b"element vertex 4\n", b"element vertex\n", "<count >= 0>"),
    "huge-count": (b"element vertex 4\n", b"element vertex 99999999999\n", "truncated"),
    "twice": (b"property float latent_1\n", b"property float latent_0\n", "appears twice"),
    "keyword": (b"element vertex", b"bogus 1\nelement vertex", "unknown header keyword"),
    "prop-first": (b"element vertex", b"property float q\nelement vertex", "before any"),
    "ascii": (b"binary_little_endian", b"ascii", "format 'ascii' not supported"),
    "magic": (b"ply\n", b"plyx\n", "first line is not 'ply'"),
    "bad-type": (b"property float rot_3\n", b"property quad rot_3\n", "unknown property type"),
}


@pytest.mark.parametrize("case", sorted(PLY_CASES))
def test_malformed_ply_header(tmp_path: Path, case: str) -> None:
    folder = tmp_path / "s"
    ply = save_scene(_scene(), folder)
    old, new, match = PLY_CASES[case]
    raw = ply.read_bytes()
    assert raw.count(old) >= 1
    ply.write_bytes(raw.replace(old, new, 1))
    _raises_naming(ValueError, ply, match, load_scene, folder)


def test_zero_quaternion_names_the_vertex(tmp_path: Path) -> None:
    s = _scene()
    s.quats[2] = 0.0
    ply = save_scene(s, tmp_path / "s")
    _raises_naming(ValueError, ply, r"zero rotation .*first at vertex 2", load_scene, ply)


def test_scene_ply_that_is_a_folder(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    save_scene(_scene(), folder)
    (folder / "scene.ply").unlink()
    (folder / "scene.ply").mkdir()
    _raises_naming(ValueError, folder / "scene.ply", "is a folder", load_scene, folder)
    (folder / "scene.json").unlink()
    (folder / "scene.json").mkdir()
    _raises_naming(ValueError, folder / "scene.json", "is a folder", load_scene, folder)


@pytest.mark.skipif(not os.path.exists("/dev/zero"), reason="no /dev/zero")
def test_devices_are_not_read() -> None:
    _raises_naming(ValueError, Path("/dev/zero"), "not a regular file", load_scene, "/dev/zero")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs here")
@pytest.mark.parametrize("name", ["scene.ply", "scene.json"])
def test_fifos_are_not_opened(tmp_path: Path, name: str) -> None:
    folder = tmp_path / "s"
    save_scene(_scene(), folder)
    (folder / name).unlink()
    os.mkfifo(folder / name)
    errors: list[BaseException] = []

    def load() -> None:
        try:
            load_scene(folder)
        except BaseException as e:  # handed to the test thread
            errors.append(e)

    t = threading.Thread(target=load, daemon=True)
    t.start()
    t.join(10)
    if t.is_alive():  # unblock the reader so the test run can end
        fd = os.open(folder / name, os.O_WRONLY | os.O_NONBLOCK)
        os.close(fd)
        pytest.fail("load_scene blocked on a FIFO")
    assert len(errors) == 1 and isinstance(errors[0], ValueError)
    assert str(folder / name) in str(errors[0]) and "not a regular file" in str(errors[0])


def test_files_over_the_size_bound_are_not_read(tmp_path: Path, monkeypatch) -> None:
    big = tmp_path / "big.ply"
    with open(big, "wb") as f:  # sparse: no disk used
        f.truncate(ply_mod.MAX_PLY_BYTES + 1)
    _raises_naming(ValueError, big, "larger than the 4294967296 byte limit", load_scene, big)
    folder = tmp_path / "s"
    save_scene(_scene(), folder)
    monkeypatch.setattr(ply_mod, "MAX_JSON_BYTES", 64)
    _raises_naming(ValueError, folder / "scene.json", "byte limit", load_scene, folder)


def test_read_bounded_missing_and_under_a_file(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    for p in (tmp_path / "nope", tmp_path / "f" / "x"):
        _raises_naming(FileNotFoundError, p, "no such file", read_bounded, p, 10)


# --- report.json ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{nope", "not valid JSON"),
        ("[1]", "top level must be a JSON object, got list"),
        ('"x"', "top level must be a JSON object, got str"),
        ('{"dataset": 3}', "dataset must be a string, got int 3"),
        ('{"dataset": null}', "dataset must be a string, got NoneType"),
        ('{"bench_key": [1]}', "bench_key must be a JSON object"),
        ('{"heldout": 1}', "heldout must be a JSON object"),
    ],
)
def test_malformed_report(tmp_path: Path, text: str, match: str) -> None:
    (tmp_path / "report.json").write_text(text)
    _raises_naming(ValueError, tmp_path / "report.json", match, read_build_report, tmp_path)
