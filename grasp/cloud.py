"""Plain point clouds for the grasp CLI and benchmark: reading, cropping, the table plane."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robot_io.files import PLY_TYPES, read_bounded
from robot_io.geometry import fit_plane_ransac

# Files larger than this are refused before they are opened: 1 GiB holds ~89 M float xyz
# points (binary) or ~30 M (ASCII), far more than a tabletop needs; a bigger file is almost
# surely the wrong one, and reading it would take the machine's memory.
MAX_CLOUD_BYTES = 1 << 30
_MAX_HEADER_BYTES = 1 << 16  # a header longer than this is not a point cloud's


@dataclass(frozen=True)
class _Layout:
    """What a validated header says about the data that follows it."""

    fmt: str  # "ascii", "binary" (PCD), "binary_compressed" (PCD), "<" / ">" (binary PLY)
    n_points: int
    offset: int  # byte offset of the data section
    columns: int  # ASCII: values per point row
    xyz: tuple[int, int, int]  # ASCII: column of x, y, z; binary: field index
    dtype: np.dtype | None  # binary: one point record
    skip_rows: int = 0  # ASCII PLY: rows of elements stored before the vertices
    total_rows: int = 0  # ASCII PLY: rows of all elements (the file must hold exactly these)
    skip_bytes: int | None = 0  # binary PLY: bytes before the vertices (None: not computable)


def read_cloud(path: str | Path) -> np.ndarray:  # [N, 3] float64
    """Points (finite ones) of a ``.pcd`` or ``.ply`` file.

    The header is read and checked against the file here (point count against the data
    actually present, fields, types) before any data is trusted; ASCII and binary PCD and PLY
    are read with numpy, compressed PCD with open3d. Raises ``FileNotFoundError`` when there
    is no file and ``ValueError`` naming the file and the problem for anything else: not a
    regular file, larger than :data:`MAX_CLOUD_BYTES`, empty, not a point cloud, a header
    that promises more points than the file holds, or data that is not numbers.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".pcd", ".ply"):
        raise ValueError(f"{path}: expected a .pcd or .ply point cloud")
    try:
        data = read_bounded(path, MAX_CLOUD_BYTES)  # a regular file, checked before opening
    except FileNotFoundError:
        raise FileNotFoundError(f"no point cloud at {path}") from None
    if not data:
        raise ValueError(f"{path}: empty file, not a point cloud")
    layout = _pcd_layout(path, data) if suffix == ".pcd" else _ply_layout(path, data)
    pts = _read_points(path, data, layout)
    return pts[np.all(np.isfinite(pts), axis=1)]


def _header_lines(data: bytes):
    """``(text, offset just after the line)`` for each line of the header region of ``data``."""
    pos, limit = 0, min(len(data), _MAX_HEADER_BYTES)
    while pos < limit:
        nl = data.find(b"\n", pos, limit)
        if nl < 0 and limit < len(data):
            return  # no line end within the header bound: not a header
        end = limit if nl < 0 else nl + 1
        yield data[pos:end].decode("latin-1").strip(), end
        pos = end


def _count(path: Path, what: str, text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise ValueError(f"{path}: {what} is {text!r}, not a non-negative integer")
    return n


_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT")


def _pcd_layout(path: Path, data: bytes) -> _Layout:
    head: dict[str, list[str]] = {}
    offset = None
    for line, end in _header_lines(data):
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        key = key.upper()
        if key not in (*_PCD_KEYS, "POINTS", "DATA"):
            raise ValueError(
                f"{path}: not a PCD point cloud (header line {line[:40]!r}; expected "
                "VERSION/FIELDS/SIZE/TYPE/COUNT/WIDTH/HEIGHT/VIEWPOINT/POINTS/DATA)"
            )
        head[key] = vals
        if key == "DATA":
            offset = end
            break
    if offset is None:
        raise ValueError(f"{path}: not a PCD point cloud (no 'DATA' line ending a header)")
    fields = head.get("FIELDS", [])
    if not all(c in fields for c in ("x", "y", "z")):
        raise ValueError(f"{path}: PCD FIELDS {fields} lack x, y and z")
    nf = len(fields)
    sizes = [_count(path, "a PCD SIZE", s) for s in head.get("SIZE", [])]
    types = [t.upper() for t in head.get("TYPE", [])]
    counts = [_count(path, "a PCD COUNT", c) for c in head.get("COUNT", ["1"] * nf)]
    if not (len(sizes) == len(types) == len(counts) == nf):
        raise ValueError(
            f"{path}: PCD header lists {nf} FIELDS but {len(sizes)} SIZE, {len(types)} TYPE "
            f"and {len(counts)} COUNT entries"
        )
    for f, s, t, c in zip(fields, sizes, types, counts, strict=True):
        if t not in ("F", "I", "U") or s not in (1, 2, 4, 8) or (t == "F" and s < 4) or c < 1:
            raise ValueError(f"{path}: PCD field {f!r} has TYPE {t} SIZE {s} COUNT {c}")
    if any(counts[fields.index(c)] != 1 for c in ("x", "y", "z")):
        raise ValueError(f"{path}: PCD fields x, y, z must have COUNT 1")
    if "WIDTH" not in head:
        raise ValueError(f"{path}: PCD header has no WIDTH")
    width = _count(path, "PCD WIDTH", (head["WIDTH"] or ["?"])[0])
    height = _count(path, "PCD HEIGHT", (head.get("HEIGHT") or ["1"])[0])
    n = width * height
    if "POINTS" in head:
        points = _count(path, "PCD POINTS", (head["POINTS"] or ["?"])[0])
        if points != n:
            raise ValueError(
                f"{path}: PCD header says POINTS {points} but WIDTH x HEIGHT = {width} x "
                f"{height} = {n}; the header is inconsistent"
            )
    fmt = (head["DATA"] or ["?"])[0].lower()
    if fmt not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(
            f"{path}: PCD DATA is {fmt!r}; expected ascii, binary or binary_compressed"
        )
    dtype = np.dtype(
        [
            (f"f{i}", f"<{t.lower()}{s}", (c,) if c > 1 else ())
            for i, (s, t, c) in enumerate(zip(sizes, types, counts, strict=True))
        ]
    )
    if fmt == "ascii":
        cols = np.cumsum([0, *counts])
        xyz = tuple(int(cols[fields.index(c)]) for c in ("x", "y", "z"))
        return _Layout("ascii", n, offset, int(cols[-1]), xyz, None)  # type: ignore[arg-type]
    xyz = tuple(fields.index(c) for c in ("x", "y", "z"))
    have = len(data) - offset
    need = n * dtype.itemsize
    if fmt == "binary_compressed" and n > 0:
        if have < 8:
            raise ValueError(f"{path}: compressed PCD data is missing (truncated file?)")
        packed, unpacked = (int(v) for v in np.frombuffer(data, "<u4", 2, offset))
        if unpacked != need:
            raise ValueError(
                f"{path}: header promises {n} points ({need} bytes) but its compressed block "
                f"unpacks to {unpacked} bytes"
            )
        if packed > have - 8:
            raise ValueError(
                f"{path}: compressed block of {packed} bytes is cut short, {have - 8} present "
                "(truncated?)"
            )
    elif fmt == "binary" and have < need:
        raise ValueError(
            f"{path}: header promises {n} points ({need} bytes of data) but the file holds "
            f"only {have} bytes after its header (truncated?)"
        )
    return _Layout(fmt, n, offset, len(fields), xyz, dtype)  # type: ignore[arg-type]


def _ply_layout(path: Path, data: bytes) -> _Layout:
    lines = _header_lines(data)
    first = next(lines, ("", 0))[0]
    if first != "ply":
        raise ValueError(f"{path}: not a PLY point cloud (the first line is not 'ply')")
    fmt, offset = None, None
    elements: list[tuple[str, int, list[tuple[str, str]]]] = []  # name, count, (type, name)
    for line, end in lines:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3:
            elements.append((tok[1], _count(path, f"PLY element {tok[1]!r} count", tok[2]), []))
        elif tok[0] == "property" and len(tok) >= 3 and elements:
            kind = "list" if tok[1] == "list" else tok[1]
            if kind != "list" and kind not in PLY_TYPES:
                raise ValueError(f"{path}: PLY property type {kind!r} is not a PLY type")
            elements[-1][2].append((kind, tok[-1]))
        elif tok[0] == "end_header":
            offset = end
            break
        else:
            raise ValueError(f"{path}: not a PLY point cloud (header line {line[:40]!r})")
    if offset is None:
        raise ValueError(f"{path}: PLY header has no 'end_header' line (truncated file?)")
    kinds = {"ascii": "ascii", "binary_little_endian": "<", "binary_big_endian": ">"}
    if fmt not in kinds:
        raise ValueError(
            f"{path}: PLY format {fmt!r}; expected ascii, binary_little_endian or binary_big_endian"
        )
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise ValueError(f"{path}: PLY has no 'element vertex', so no points")
    k = names.index("vertex")
    _, n, props = elements[k]
    pnames = [p[1] for p in props]
    if not all(c in pnames for c in ("x", "y", "z")):
        raise ValueError(f"{path}: PLY vertex properties {pnames} lack x, y and z")
    if any(t == "list" for t, _ in props):
        raise ValueError(f"{path}: PLY vertices with list properties are not supported")
    xyz = tuple(pnames.index(c) for c in ("x", "y", "z"))
    if kinds[fmt] == "ascii":
        skip = sum(e[1] for e in elements[:k])
        total = sum(e[1] for e in elements)
        return _Layout("ascii", n, offset, len(props), xyz, None, skip, total)  # type: ignore[arg-type]
    end = kinds[fmt]
    dtype = np.dtype([(f"f{i}", f"{end}{PLY_TYPES[t]}") for i, (t, _) in enumerate(props)])
    skip_bytes: int | None = 0
    for _, cnt, pr in elements[:k]:
        if any(t == "list" for t, _ in pr):
            skip_bytes = None  # sizes vary row by row: found by reading those rows
            break
        skip_bytes += cnt * sum(np.dtype(PLY_TYPES[t]).itemsize for t, _ in pr)  # type: ignore[operator]
    have, need = len(data) - offset, n * dtype.itemsize + (skip_bytes or 0)
    if have < need:
        raise ValueError(
            f"{path}: header promises {n} vertices ({need} bytes of data) but the file holds "
            f"only {have} bytes after its header (truncated?)"
        )
    return _Layout(end, n, offset, len(props), xyz, dtype, skip_bytes=skip_bytes)  # type: ignore[arg-type]


def _read_points(path: Path, data: bytes, layout: _Layout) -> np.ndarray:  # [N, 3]
    n = layout.n_points
    if layout.fmt == "ascii":
        rows = [r for r in (ln.strip() for ln in data[layout.offset :].split(b"\n")) if r]
        expected = layout.total_rows or n
        if len(rows) != expected:
            what = "points" if expected == n else "element rows (vertices and the rest)"
            raise ValueError(
                f"{path}: header promises {expected} {what} but the file holds {len(rows)} "
                f"data rows ({'truncated?' if len(rows) < expected else 'extra rows'})"
            )
        rows = rows[layout.skip_rows : layout.skip_rows + n]
        tokens = b" ".join(rows).split()
        if len(tokens) != n * layout.columns:
            k = next(i for i, r in enumerate(rows) if len(r.split()) != layout.columns)
            raise ValueError(
                f"{path}: data row {k} has {len(rows[k].split())} values, expected "
                f"{layout.columns} (one per field)"
            )
        try:
            table = np.array(tokens).astype(np.float64).reshape(n, layout.columns)
        except ValueError as e:
            raise ValueError(f"{path}: data is not numbers ({e})") from None
        return table[:, list(layout.xyz)] if n else np.zeros((0, 3))
    if n == 0:
        return np.zeros((0, 3))
    if layout.fmt == "binary_compressed" or layout.skip_bytes is None:
        return _read_open3d(path, n)
    assert layout.dtype is not None
    rec = np.frombuffer(
        data, layout.dtype, count=n, offset=layout.offset + (layout.skip_bytes or 0)
    )
    return np.stack([rec[f"f{i}"].astype(np.float64) for i in layout.xyz], axis=1)


def _read_open3d(path: Path, n: int) -> np.ndarray:  # [N, 3]
    """A compressed PCD (or a PLY with faces before its vertices), header already checked."""
    try:
        import open3d as o3d
    except ImportError:  # open3d needs system libraries (libusb) some machines lack
        raise ValueError(
            f"{path}: reading this layout (compressed PCD, or PLY faces before vertices) needs "
            "open3d, which does not load here; re-save it as ASCII or binary"
        ) from None
    pts = np.asarray(o3d.io.read_point_cloud(str(path)).points, dtype=np.float64)
    if len(pts) > n:
        raise ValueError(f"{path}: open3d read {len(pts)} points, the header says {n}")
    return pts


def write_ply(path: str | Path, points: np.ndarray) -> Path:  # points [N, 3]
    """An ASCII PLY of the points (readable by open3d and the reader above)."""
    path = Path(path)
    pts = np.asarray(points, dtype=np.float64)
    head = f"ply\nformat ascii 1.0\nelement vertex {len(pts)}\n"
    head += "property float x\nproperty float y\nproperty float z\nend_header\n"
    body = "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in pts)
    path.write_text(head + body + ("\n" if len(pts) else ""))
    return path


def segment_plane(
    points: np.ndarray,  # [N, 3]
    distance_m: float = 0.005,
    iterations: int = 500,
    seed: int = 0,
    towards: np.ndarray | None = None,  # [3] the normal is flipped to face this point
) -> tuple[np.ndarray, np.ndarray]:  # plane [4] (unit n, d), inlier mask [N]
    """The dominant plane by RANSAC (open3d ``segment_plane``; numpy without it)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        raise ValueError(f"points: need at least 3 to fit a plane, got {len(pts)}")
    try:
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.utility.random.seed(seed)
        plane, _ = pcd.segment_plane(distance_m, 3, iterations)
        plane = np.asarray(plane, dtype=np.float64)
    except ImportError:  # open3d needs system libraries some machines lack
        rng = np.random.default_rng(seed)
        n, d = fit_plane_ransac(pts, distance_m, iterations, rng, refine=False)
        plane = np.r_[n, d]
    plane = plane / np.linalg.norm(plane[:3])
    if towards is not None and plane[:3] @ towards + plane[3] < 0:
        plane = -plane
    inliers = np.abs(pts @ plane[:3] + plane[3]) < distance_m
    return plane, inliers


def crop_mask(
    points: np.ndarray,  # [N, 3]
    box_min: np.ndarray,  # [3]
    box_max: np.ndarray,  # [3]
) -> np.ndarray:  # [N] bool
    """Points inside the axis-aligned box."""
    return np.all((points >= box_min) & (points <= box_max), axis=1)
