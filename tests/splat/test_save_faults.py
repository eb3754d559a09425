"""Saving a scene when the process dies or the disk fills: the old scene stays loadable.

The unit tests of the folder swap are in test_scene_files.py; these inject the faults for
real: a writer killed with SIGKILL at several points of its save, and a file system that
runs out of space.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import pytest
import torch

from splat.ply import load_scene, save_scene
from splat.scene import GaussianScene

REPO = Path(__file__).resolve().parents[2]


def _scene(n: int, seed: int) -> GaussianScene:
    g = torch.Generator().manual_seed(seed)
    return GaussianScene(
        means=torch.randn(n, 3, generator=g),
        quats=torch.randn(n, 4, generator=g),
        latents=torch.randn(n, 8, generator=g),
        metadata={"seed": seed},
    )


def _siblings(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}."))


# A writer that saves scene after scene into one folder and says when each one is complete.
WRITER = textwrap.dedent(
    """
    import sys, torch
    from splat.ply import save_scene
    from splat.scene import GaussianScene
    out, n = sys.argv[1], int(sys.argv[2])
    for k in range(1, 10_000):
        g = torch.Generator().manual_seed(k)
        s = GaussianScene(
            means=torch.randn(n, 3, generator=g), quats=torch.randn(n, 4, generator=g),
            latents=torch.randn(n, 8, generator=g), metadata={"seed": k},
        )
        print("saving", k, flush=True)
        save_scene(s, out)
        print("saved", k, flush=True)
    """
)


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [0.02, 0.2])
def test_kill_9_during_a_save_leaves_a_loadable_scene(tmp_path: Path, delay_s: float) -> None:
    n = 150_000  # one save takes ~0.25 s here: the delays kill it early and late in a save
    out = tmp_path / "scene"
    save_scene(_scene(n, seed=0), out)
    child = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(out), str(n)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout.readline().split() == ["saving", "1"]
        assert child.stdout.readline().split() == ["saved", "1"]
        assert child.stdout.readline().split() == ["saving", "2"]
        time.sleep(delay_s)
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=30)
    said = ["saved 1", *child.stdout.read().splitlines()]
    last_saved = max(int(x.split()[1]) for x in said if x.startswith("saved"))
    scene = load_scene(out)  # whatever stage it died in, one complete scene is there
    # The one saved last, or the one it was saving if it died after the swap.
    assert scene.metadata["seed"] in (last_saved, last_saved + 1), (scene.metadata, said)
    assert len(scene) == n
    # The next save cleans what the killed one left and replaces the scene whole.
    save_scene(_scene(10, seed=0), out)
    assert load_scene(out).metadata == {"seed": 0} and not _siblings(out)


def test_a_scene_killed_between_the_two_renames_loads_at_once(tmp_path: Path) -> None:
    out = tmp_path / "scene"
    save_scene(_scene(10, seed=0), out)
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    pid = int(dead.stdout)  # a process that has exited
    out.rename(tmp_path / f".scene.old-{pid}-{uuid.uuid4().hex[:8]}")  # the swap's first rename
    assert load_scene(out).metadata == {"seed": 0} and not _siblings(out)


@pytest.fixture
def small_fs(tmp_path: Path):
    """A 256 KiB tmpfs (needs root and mount rights; skipped without them)."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True
    )
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_full_disk_during_a_save_is_one_clear_error_and_the_old_scene_stays(
    small_fs: Path,
) -> None:
    out = small_fs / "scene"
    save_scene(_scene(500, seed=0), out)  # ~50 KiB
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(OSError) as e:
        save_scene(_scene(5_000, seed=1), out)  # ~500 KiB: does not fit beside the old one
    msg = str(e.value)
    assert f"save_scene: {out}" in msg and "No space left on device" in msg, msg
    assert "is as it was" in msg, msg
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert not _siblings(out)  # the half-written copy is gone: the space is free again
    assert load_scene(out).metadata == {"seed": 0}


def test_a_removal_killed_after_its_marker_leaves_nothing_behind(tmp_path: Path) -> None:
    # The old copy's files go first and its marker last: what a kill can leave is a folder
    # that still carries the marker, or an empty one; the next save removes either.
    out = tmp_path / "scene"
    save_scene(_scene(10, seed=0), out)
    code = "import os; print(os.getpid())"
    pid = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout)
    (tmp_path / f".scene.old-{pid}-{uuid.uuid4().hex[:8]}").mkdir()  # emptied, then killed
    keep = tmp_path / f".scene.old-{pid}-{uuid.uuid4().hex[:8]}"
    keep.mkdir()
    (keep / "notes.txt").write_text("not ours: no marker")  # never deleted
    save_scene(_scene(10, seed=1), out)
    assert load_scene(out).metadata == {"seed": 1}
    assert _siblings(out) == [keep.name]
