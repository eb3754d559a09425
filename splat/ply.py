"""Save / load a :class:`GaussianScene` as a standard 3DGS ``.ply`` plus a JSON sidecar.

A scene directory holds:

- ``scene.ply``: binary little-endian, one ``vertex`` element with float32 properties
  ``x y z nx ny nz f_dc_0..2 opacity scale_0..2 rot_0..3 latent_0..D-1`` (normals are
  zeros, as 3DGS writes them; ``opacity`` is the logit, ``scale_*`` the log, ``rot_*`` wxyz).
  Other splat viewers open it and ignore the latents.
- ``scene.json``: format name, version, latent dimension, decoder config, metadata.
- ``decoder.pt``: the decoder's ``state_dict`` when the scene has one.
- ``objects.json``: the object list (:mod:`splat.scene_objects`) when it is not empty; a
  folder without it (written before lists existed) loads with an empty list.
- ``.graspsplats``: the marker that says this program wrote the folder (format tag, version).

Files are data: ``scene.json`` names its decoder by one of :data:`splat.decoders.DECODERS`
(the project's own classes, never an importable path), with checked constructor arguments,
and the weights are read with ``torch.load(weights_only=True)``. Every file is checked before
it is opened (a regular file, under :data:`MAX_PLY_BYTES` / :data:`MAX_JSON_BYTES` /
``MAX_DECODER_BYTES``), and every malformed field is a ValueError naming the file.

Writes are whole-folder swaps (:func:`robot_io.files.replace_folder`): a crash or a full disk
leaves the old scene or the new one, never a mix, and a folder this program did not write is
never replaced. Values round-trip bit-exactly (float32).
"""

from __future__ import annotations

import io
import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robot_io.files import (
    PLY_TYPES,
    check_out_folder,
    read_bounded,
    read_json_file,
    replace_folder,
    restore_interrupted,
)
from robot_io.files import json_kind as _kind
from splat.decoders import (
    DECODER_NAME,
    DECODERS,
    MAX_DECODER_BYTES,
    build_decoder,
    check_decoder_config,
)
from splat.scene import GaussianScene
from splat.scene_folder import JSON_NAME, OBJECTS_NAME, PLY_NAME
from splat.scene_folder import is_saved_scene as is_saved_scene  # its home: no torch there
from splat.scene_objects import objects_from_json, objects_to_json

FORMAT = "graspsplats-scene"
VERSION = 1
SCENE_FILES = frozenset({PLY_NAME, JSON_NAME, DECODER_NAME, OBJECTS_NAME})

# Files larger than these are refused before they are read. A .ply of 30 M Gaussians with 16
# latents is ~4 GB; scene.json holds the ground-truth labels (~5.3 bytes per Gaussian) and so
# grows with the scene: 64 MiB is ~12 M labelled Gaussians.
MAX_PLY_BYTES = 4 * 2**30
MAX_JSON_BYTES = 64 * 2**20
MAX_OBJECTS_BYTES = 64 * 2**20  # ~7 bytes per listed Gaussian index: ~9 M of them

_BASE = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    + [f"scale_{i}" for i in range(3)]
    + [f"rot_{i}" for i in range(4)]
)


# --- scene.json ---------------------------------------------------------------------------
def _int_field(meta: dict[str, Any], key: str, where: Path, lo: int, hi: int | None) -> int:
    v = meta[key]
    if type(v) is not int:
        raise ValueError(f"{where}: {key} must be an integer, got {_kind(v)}")
    if v < lo or (hi is not None and v > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{where}: {key} = {v} must be {bound}")
    return v


def read_scene_json(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A checked ``scene.json``: our format tag, an integer version this code reads,
    ``latent_dim``/``gaussians`` non-negative integers, ``metadata`` an object and
    ``decoder`` null or a known decoder (:func:`check_decoder_config`)."""
    path = Path(path)
    meta = read_json_file(path, MAX_JSON_BYTES)
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if "version" not in meta:
        raise ValueError(f"{path}: version is missing")
    version = _int_field(meta, "version", path, 1, None)
    if version > VERSION:
        raise ValueError(f"{path}: version {version} is newer than {VERSION}; update graspsplats")
    for key in ("latent_dim", "gaussians"):
        if key in meta:
            _int_field(meta, key, path, 0, None)
    if not isinstance(meta.get("metadata", {}), dict):
        raise ValueError(f"{path}: metadata must be an object, got {_kind(meta['metadata'])}")
    if meta.get("decoder") is not None:
        check_decoder_config(meta["decoder"], str(path))
    return meta


# --- the .ply -----------------------------------------------------------------------------
def scene_to_ply_bytes(scene: GaussianScene) -> bytes:
    """The ``.ply`` file contents of ``scene`` (header + one packed float32 record per
    Gaussian, built as a numpy structured array)."""
    d = scene.latent_dim
    names = _BASE + [f"latent_{i}" for i in range(d)]
    n = len(scene)
    cols = np.zeros((n, len(names)), dtype="<f4")

    def put(start: int, t: torch.Tensor) -> None:
        a = t.detach().to("cpu", torch.float32).numpy().reshape(n, -1)
        cols[:, start : start + a.shape[1]] = a

    put(0, scene.means)  # normals (3:6) stay zero
    put(6, scene.sh_dc)
    put(9, scene.opacity_logits)
    put(10, scene.log_scales)
    put(13, scene.quats)
    if d:
        put(17, scene.latents)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment {FORMAT} v{VERSION}\n"
        f"element vertex {n}\n"
        + "".join(f"property float {name}\n" for name in names)
        + "end_header\n"
    )
    # A C-contiguous [n, P] float32 array has exactly the layout of the structured record.
    return header.encode("ascii") + cols.tobytes()


def _parse_header(path: Path, raw: bytes) -> tuple[np.dtype, int, int]:
    """(vertex dtype, vertex count, byte offset of the data) of a binary .ply; ValueError
    naming the file and the header line for anything malformed."""
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a .ply file (no 'ply' magic / 'end_header')")
    nl = raw.find(b"\n", end)
    offset = nl + 1 if nl >= 0 else len(raw)
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    if not lines or lines[0].strip() != "ply":
        raise ValueError(f"{path}: not a .ply file (first line is not 'ply')")
    fmt, count, props, element = None, None, [], None
    for no, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        where = f"{path}: header line {no} {line.strip()!r}"
        if parts[0] == "format":
            if len(parts) != 3:
                raise ValueError(f"{where}: expected 'format <type> <version>'")
            fmt = parts[1]
        elif parts[0] == "element":
            if len(parts) != 3 or not re.fullmatch(r"[0-9]+", parts[2]):
                raise ValueError(f"{where}: expected 'element <name> <count >= 0>'")
            element = parts[1]
            if element == "vertex":
                if count is not None:
                    raise ValueError(f"{where}: a second 'element vertex'")
                count = int(parts[2])
            elif count is None:
                raise ValueError(f"{path}: element {element!r} before 'vertex' is not supported")
        elif parts[0] == "property":
            if element is None:
                raise ValueError(f"{where}: property before any 'element'")
            if element != "vertex":
                continue
            if len(parts) > 1 and parts[1] == "list":
                raise ValueError(f"{path}: list property {parts[-1]!r} in vertex element")
            if len(parts) != 3:
                raise ValueError(f"{where}: expected 'property <type> <name>'")
            if parts[1] not in PLY_TYPES:
                raise ValueError(f"{path}: unknown property type {parts[1]!r}")
            if any(parts[2] == name for name, _ in props):
                raise ValueError(f"{where}: property {parts[2]!r} appears twice")
            props.append((parts[2], "<" + PLY_TYPES[parts[1]]))
        else:
            raise ValueError(f"{where}: unknown header keyword {parts[0]!r}")
    if fmt != "binary_little_endian":
        raise ValueError(f"{path}: format {fmt!r} not supported (need binary_little_endian)")
    if count is None:
        raise ValueError(f"{path}: no 'element vertex' in header")
    if not props:
        raise ValueError(f"{path}: the vertex element has no properties")
    return np.dtype(props), count, offset


def ply_bytes_to_arrays(path: Path, raw: bytes) -> dict[str, np.ndarray]:
    """Property name -> float32 column [N] of a binary little-endian .ply."""
    dtype, count, offset = _parse_header(path, raw)
    need = offset + count * dtype.itemsize
    if len(raw) < need:
        raise ValueError(
            f"{path}: truncated: header says {count} vertices ({need} bytes), file has {len(raw)}"
        )
    rec = np.frombuffer(raw, dtype=dtype, count=count, offset=offset)
    return {name: np.ascontiguousarray(rec[name], dtype=np.float32) for name in dtype.names}


# --- writing ------------------------------------------------------------------------------
def scene_files(scene: GaussianScene) -> dict[str, bytes]:
    """The files of ``scene``'s folder by name (``scene.ply``, ``scene.json``, and
    ``decoder.pt`` when it has a decoder), every check done before anything is written:
    JSON-safe metadata, a known decoder that its config rebuilds, sizes it can be read at."""
    try:
        json.dumps(scene.metadata)
    except (TypeError, ValueError) as e:
        raise ValueError(f"save_scene: scene.metadata is not JSON-serialisable: {e}") from e
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "gaussians": len(scene),
        "latent_dim": scene.latent_dim,
        "color_encoding": "sh_dc (rgb = clamp(0.5 + 0.28209479177387814 * f_dc, 0, 1))",
        "decoder": None,
        "metadata": scene.metadata,
    }
    files = {PLY_NAME: scene_to_ply_bytes(scene)}
    if scene.decoder is not None:
        meta["decoder"] = {**_checked_decoder_config(scene), "file": DECODER_NAME}
        buf = io.BytesIO()
        torch.save({k: v.detach().cpu() for k, v in scene.decoder.state_dict().items()}, buf)
        files[DECODER_NAME] = buf.getvalue()
    files[JSON_NAME] = json.dumps(meta, indent=2).encode()
    if scene.objects:
        files[OBJECTS_NAME] = objects_to_json(scene.objects, len(scene))
    limits = {
        PLY_NAME: MAX_PLY_BYTES,
        JSON_NAME: MAX_JSON_BYTES,
        DECODER_NAME: MAX_DECODER_BYTES,
        OBJECTS_NAME: MAX_OBJECTS_BYTES,
    }
    for name, data in files.items():
        if len(data) > limits[name]:  # it could be written but never read back
            raise ValueError(
                f"save_scene: {name} would be {len(data)} bytes, over the {limits[name]} byte "
                "limit that load_scene reads"
            )
    return files


def _checked_decoder_config(scene: GaussianScene) -> dict[str, Any]:
    """The scene's decoder config, refused unless load_scene can rebuild that decoder."""
    where = "save_scene: scene.decoder_config"
    if not scene.decoder_config:
        raise ValueError(
            "save_scene: the scene has a decoder but no decoder_config; attach it with "
            "scene.set_decoder(module, **constructor_kwargs) so it can be rebuilt"
        )
    spec, kwargs = check_decoder_config(scene.decoder_config, where)
    if type(scene.decoder) is not spec.cls():
        raise ValueError(
            f"{where}: names {spec.qualname} but the decoder is a {type(scene.decoder).__name__}"
        )
    want = {k: tuple(v.shape) for k, v in spec.cls()(**kwargs).state_dict().items()}
    have = {k: tuple(v.shape) for k, v in scene.decoder.state_dict().items()}
    if want != have:
        raise ValueError(f"{where}: kwargs {kwargs} do not rebuild the decoder's shapes")
    return {"class": spec.name, "kwargs": kwargs}


def save_scene(scene: GaussianScene, directory: str | os.PathLike[str]) -> Path:
    """Write ``scene`` as the folder ``directory`` and return the path of its ``scene.ply``.

    The folder is replaced whole (:func:`replace_folder`): it may be absent, empty, or a
    scene folder this program wrote (or an older version: :func:`_is_unmarked_scene`);
    anything else is refused and left as it was.
    """
    out = Path(directory)
    label = f"save_scene: {out}"
    check_out_folder(out, FORMAT, SCENE_FILES, label, _is_unmarked_scene)  # fail fast
    replace_folder(out, FORMAT, SCENE_FILES, scene_files(scene), label, _is_unmarked_scene)
    return out / PLY_NAME


def _is_unmarked_scene(folder: Path, names: list[str]) -> bool:
    """A scene folder saved before markers existed: only scene files, our format tag."""
    if not set(names) <= SCENE_FILES or JSON_NAME not in names:
        return False
    try:
        return read_json_file(folder / JSON_NAME).get("format") == FORMAT
    except (OSError, ValueError):
        return False


# --- loading ------------------------------------------------------------------------------


def load_scene(path: str | os.PathLike[str]) -> GaussianScene:
    """Read a scene directory (or its ``scene.ply``, or any 3DGS ``.ply``).

    Without ``scene.json`` the latent dimension is the number of ``latent_*`` properties.
    Raises FileNotFoundError when the .ply is absent and ValueError naming the file for
    anything malformed: a file that is not regular or too large, a bad header or sidecar
    field, NaN/inf values, a zero rotation, missing properties, an unknown decoder, or a
    latent dimension that disagrees with ``scene.json``.
    """
    path = Path(path)
    restore_interrupted(path)  # a save killed mid-swap: its last complete copy comes back
    ply = path / PLY_NAME if path.is_dir() else path
    sidecar = ply.with_name(JSON_NAME)
    meta = read_scene_json(sidecar) if os.path.lexists(sidecar) else None
    cols = ply_bytes_to_arrays(ply, read_bounded(ply, MAX_PLY_BYTES))
    required = [n for n in _BASE if not n.startswith("n")]  # normals are optional
    missing = [n for n in required if n not in cols]
    if missing:
        raise ValueError(f"{ply}: missing vertex properties {missing}")
    d_ply = sum(1 for n in cols if n.startswith("latent_"))
    latent_names = [f"latent_{i}" for i in range(d_ply)]
    if any(n not in cols for n in latent_names):
        raise ValueError(f"{ply}: latent properties are not numbered latent_0..latent_{d_ply - 1}")
    n = len(cols["x"])
    if meta is not None and meta.get("latent_dim", d_ply) != d_ply:
        raise ValueError(
            f"{ply}: has {d_ply} latent properties but {sidecar} says latent_dim="
            f"{meta['latent_dim']}"
        )
    if meta is not None and meta.get("gaussians", n) != n:
        raise ValueError(f"{ply}: has {n} vertices but {sidecar} says {meta['gaussians']}")
    for name in required + latent_names:
        bad = ~np.isfinite(cols[name])
        if bad.any():
            raise ValueError(
                f"{ply}: property {name!r} has {int(bad.sum())} non-finite value(s) (NaN/inf), "
                f"first at vertex {int(np.argmax(bad))}"
            )
    # A zero quaternion has no rotation: rendering would divide by its norm.
    zero = sum(cols[f"rot_{i}"].astype(np.float64) ** 2 for i in range(4)) == 0
    if zero.any():
        raise ValueError(
            f"{ply}: {int(zero.sum())} vertex(es) have a zero rotation (rot_0..rot_3 all 0), "
            f"first at vertex {int(np.argmax(zero))}"
        )

    def stack(names: list[str]) -> torch.Tensor:
        if not names:
            return torch.zeros(n, 0)
        return torch.from_numpy(np.stack([cols[k] for k in names], axis=1))

    scene = GaussianScene(
        means=stack(["x", "y", "z"]),
        quats=stack([f"rot_{i}" for i in range(4)]),
        log_scales=stack([f"scale_{i}" for i in range(3)]),
        opacity_logits=torch.from_numpy(cols["opacity"]),
        sh_dc=stack([f"f_dc_{i}" for i in range(3)]),
        latents=stack(latent_names),
        metadata=(meta or {}).get("metadata", {}),
    )
    dec_cfg = (meta or {}).get("decoder")
    if dec_cfg is not None:
        scene.decoder = build_decoder(sidecar, dec_cfg, d_ply, sidecar.with_name(DECODER_NAME))
        name = DECODERS[dec_cfg["class"]].name
        scene.decoder_config = {"class": name, "kwargs": dec_cfg.get("kwargs", {})}
    listing = ply.with_name(OBJECTS_NAME)
    if meta is not None and os.path.lexists(listing):  # only a scene folder has a list
        scene.objects = objects_from_json(read_json_file(listing, MAX_OBJECTS_BYTES), listing, n)
    return scene
