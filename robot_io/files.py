"""Files this program reads and folders it writes, safely.

- Reading: :func:`read_bounded` reads a regular file of at most a given size, refusing
  anything else before it is opened (a FIFO would block the open, ``/dev/zero`` would read
  until memory runs out); :func:`read_json_file` reads a JSON object that way.
- Writing: :func:`replace_folder` makes a folder hold exactly the given files by a
  whole-folder swap. The new folder is written beside the old one under a hidden name, with a
  ``.graspsplats`` marker (format tag, version) that says this program wrote it, then renamed
  into place; a crash or a full disk leaves the old folder or the new one, never a mix. A
  folder this program did not write is never replaced (:func:`check_out_folder`).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import stat
import tempfile
import uuid
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

MARKER_NAME = ".graspsplats"  # {"format": <tag>, "version": 1} in every folder we write
MARKER_VERSION = 1
DEFAULT_JSON_BYTES = 64 * 2**20  # JSON files larger than this are refused unread
_MAX_MARKER_BYTES = 4096

# numpy dtype of each PLY property type (the scene reader and the point-cloud reader)
PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip

# (folder, its file names) -> whether it is one this program wrote before markers existed
Legacy = Callable[[Path, list[str]], bool]


def json_kind(v: Any) -> str:
    """A JSON value as an error message names it: ``null``, or its type and value (short)."""
    return "null" if v is None else f"{type(v).__name__} {v!r}"[:80]


def read_bounded(path: str | os.PathLike[str], limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    Anything else is refused before it is opened: a FIFO would block the open and a device
    (``/dev/zero``) would read until memory runs out. FileNotFoundError when it is absent,
    ValueError (naming the file) otherwise.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        raise FileNotFoundError(f"{path}: no such file") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read it: {e.strerror}") from e
    _check_regular(path, st, limit)
    try:  # O_NONBLOCK: a FIFO swapped in after the stat still cannot block the open
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such file") from None
    except OSError as e:
        raise ValueError(f"{path}: cannot read it: {e.strerror}") from e
    with os.fdopen(fd, "rb") as f:
        _check_regular(path, os.fstat(f.fileno()), limit)
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"{path}: larger than the {limit} byte limit for this file")
    return data


def _check_regular(path: Path, st: os.stat_result, limit: int) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{path}: is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path}: not a regular file (a device, FIFO or socket); not read")
    if st.st_size > limit:
        raise ValueError(
            f"{path}: {st.st_size} bytes, larger than the {limit} byte limit for this file"
        )


def read_json_file(path: str | os.PathLike[str], limit: int = DEFAULT_JSON_BYTES) -> dict[str, Any]:
    """The JSON object in ``path`` (bounded as :func:`read_bounded`); ValueError naming the
    file when it is not UTF-8 JSON or not an object."""
    raw = read_bounded(path, limit)
    try:
        obj = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text: {e}") from e
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON: {e}") from e
    except RecursionError as e:
        raise ValueError(f"{path}: JSON nested too deeply") from e
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: top level must be a JSON object, got {type(obj).__name__}")
    return obj


def check_out_folder(
    out: str | os.PathLike[str],
    kind: str,
    allowed: frozenset[str],
    label: str,
    legacy: Legacy | None = None,
) -> None:
    """ValueError (starting with ``label``) unless ``replace_folder(out, kind, ...)`` may
    write ``out``: it is absent or an empty folder, or carries this program's ``kind``
    marker (or ``legacy`` says an older version wrote it) and holds only ``allowed`` files;
    its parent can be created and written."""
    try:
        _check_out_folder(Path(os.path.abspath(out)), kind, allowed, label, legacy)
    except PermissionError as e:
        raise ValueError(f"{label}: permission denied: {e}") from e


def _check_out_folder(
    out: Path, kind: str, allowed: frozenset[str], label: str, legacy: Legacy | None
) -> None:
    if not out.name:
        raise ValueError(f"{label}: not a folder name")
    if out.exists() and not out.is_dir():
        raise ValueError(f"{label} exists and is not a folder")
    anc = out.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"{label} is under {anc}, which is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ValueError(f"{label}: cannot write in {anc} (permission denied)")
    if not out.is_dir():
        return
    names = sorted(p.name for p in out.iterdir())
    if not names:
        return
    found = _read_marker(out)
    extra = [n for n in names if n not in allowed and n != MARKER_NAME]
    if found == kind or (found is None and legacy is not None and legacy(out, names)):
        if not extra:
            return
        raise ValueError(
            f"{label} also holds files this program does not write ({', '.join(extra[:5])}); "
            "refusing to replace it. Move them away, or choose a new or empty folder."
        )
    if found is not None:
        raise ValueError(
            f"{label} is a {found} folder (its {MARKER_NAME} says so), not a {kind} one; "
            "refusing to replace it. Choose another folder."
        )
    ours = [n for n in names if n in allowed]
    if ours:
        raise ValueError(
            f"{label} has {', '.join(ours[:3])} but no {MARKER_NAME} marker, so this program "
            "did not write it (or an older version did); refusing to replace it. Delete it "
            "yourself, or choose a new or empty folder."
        )
    raise ValueError(
        f"{label} is a non-empty folder that this program did not write; refusing to replace "
        "it. Choose a new or empty folder."
    )


def _read_marker(folder: Path) -> str | None:
    """The format tag of ``folder``'s marker, or None when it has no valid one."""
    path = folder / MARKER_NAME
    if not os.path.lexists(path):
        return None
    try:
        m = read_json_file(path, _MAX_MARKER_BYTES)
    except (OSError, ValueError):
        return None
    tag = m.get("format")
    ok = isinstance(tag, str) and tag.startswith("graspsplats-") and type(m.get("version")) is int
    return tag if ok else None


def replace_folder(
    out: str | os.PathLike[str],
    kind: str,
    allowed: frozenset[str],
    files: Mapping[str, bytes],
    label: str,
    legacy: Legacy | None = None,
) -> Path:
    """Make ``out`` a folder holding exactly ``files`` (name -> bytes) and a ``kind`` marker.

    Checked first (:func:`check_out_folder`). Written into a hidden sibling
    ``.NAME.tmp-PID-HEX``, then swapped in (:func:`swap_folder`); on any error the temporary
    folder is removed and ``out`` is as it was. What a killed earlier write left beside
    ``out`` (our marked ``.tmp-``/``.old-`` folders of a dead process) is cleaned first.
    """
    out = Path(os.path.abspath(out))
    check_out_folder(out, kind, allowed, label, legacy)
    if not set(files) <= allowed:
        raise ValueError(f"{label}: files {sorted(set(files) - allowed)} are not {kind} files")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _clean_stale(out)
        tmp = _sibling(out, "tmp")
        tmp.mkdir()
    except PermissionError as e:
        raise ValueError(f"{label}: cannot write in {out.parent} (permission denied)") from e
    try:
        # The marker goes first, so that even a killed run's temporary folder carries it.
        marker = {"format": kind, "version": MARKER_VERSION}
        writes = {MARKER_NAME: json.dumps(marker).encode() + b"\n", **files}
        for name, data in writes.items():
            try:
                _write_file(tmp / name, data)
            except OSError as e:  # disk full, quota, I/O error: say which write, keep out
                raise OSError(
                    e.errno, f"{label}: writing {name} failed ({e.strerror}); {out} is as it was"
                ) from e
        _fsync_dir(tmp)
        check_out_folder(out, kind, allowed, label, legacy)  # again: it may have changed
        swap_folder(tmp, out)
    finally:
        if tmp.exists():
            _remove_ours(tmp)
    _fsync_dir(out.parent)
    return out


def swap_folder(tmp: Path, out: Path) -> None:
    """Rename ``tmp`` to ``out``, replacing what is there. POSIX cannot exchange two folders
    atomically: the old one is moved aside first, put back if the second rename fails, and
    deleted only after, so ``out`` is at every instant the old folder or the new one (or,
    between the renames, absent)."""
    if not out.exists() or not any(out.iterdir()):
        tmp.rename(out)  # rename(2) replaces an empty folder
        return
    old = _sibling(out, "old")
    out.rename(old)
    try:
        tmp.rename(out)
    except BaseException:
        old.rename(out)
        raise
    if old.is_symlink():  # out was a link to a folder: drop the link, keep what it pointed to
        old.unlink()
    else:
        _remove_ours(old)


def _sibling(out: Path, what: str) -> Path:
    return out.with_name(f".{out.name}.{what}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def restore_interrupted(out: str | os.PathLike[str]) -> bool:
    """Put back the last complete copy of ``out`` when a write killed between the two
    renames of :func:`_swap` left ``out`` missing; whether it did. Readers call this, so a
    scene is loadable at once after a crash, not only after the next save."""
    out = Path(os.path.abspath(out))
    if os.path.lexists(out) or not out.parent.is_dir():
        return False
    for p, what in _dead_siblings(out):
        if what == "old":
            p.rename(out)  # renamed back, never deleted: even a folder without our marker
            return True
    return False


def _dead_siblings(out: Path) -> list[tuple[Path, str]]:
    """The folders named by :func:`_sibling` for ``out`` whose writing process is gone."""
    pattern = re.compile(rf"\.{re.escape(out.name)}\.(tmp|old)-([0-9]+)-[0-9a-f]{{8}}")
    found = []
    for p in sorted(out.parent.iterdir()):
        m = pattern.fullmatch(p.name)
        if m and not p.is_symlink() and p.is_dir() and not _pid_alive(int(m[2])):
            found.append((p, m[1]))
    return found


def _clean_stale(out: Path) -> None:
    """Remove what a killed write of ``out`` left beside it: its temporary folders, and the
    old copy it had moved aside (put back instead when ``out`` itself is missing). Only
    folders named by :func:`_sibling` whose process is gone and that carry our marker (or
    are empty: a removal killed after its marker went)."""
    restore_interrupted(out)
    for p, _ in _dead_siblings(out):
        if _read_marker(p) is not None:
            _remove_ours(p)
        elif not any(p.iterdir()):
            p.rmdir()


def _remove_ours(folder: Path) -> None:
    """Delete a folder we wrote, its marker last: a removal killed half-way leaves a folder
    that still says it is ours (and is cleaned next time), never an unmarked half."""
    marker = folder / MARKER_NAME
    for p in folder.iterdir():
        if p == marker:
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    marker.unlink(missing_ok=True)
    try:
        folder.rmdir()
    except OSError:
        shutil.rmtree(folder, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    if pid <= 0 or pid == os.getpid():
        return True  # ours (another thread), or not a pid we write: leave it
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:
        return True  # another user's live process
    return True


def write_file_atomic(path: str | os.PathLike[str], data: bytes, mode: int = 0o644) -> Path:
    """``data`` as the file ``path`` (permissions ``mode``): written to a temporary file
    beside it, synced and renamed over it, so that a reader finds the old file or the new
    one, never half."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, mode)  # mkstemp's file is the owner's alone
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _write_file(path: Path, data: bytes) -> None:
    with open(path, "xb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    # Makes the renames durable; not every file system lets a folder be opened.
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
