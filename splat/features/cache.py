"""On-disk cache of reference features: computed once per view, keyed by content.

The key is a SHA-256 of the frame's image bytes, its simulator labels (when present) and the
backend's :meth:`~splat.features.protocols.FeatureSource.cache_key`; depth and pose are left
out because no backend looks at them, so re-posing a data set keeps its features. Files are
``<key>.npz`` (float16 maps), written under a temporary name and renamed, so a crash never
leaves a half-written entry; an unreadable entry is recomputed, not trusted.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import uuid
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from robot_io.frame import Frame
from robot_io.progress import ProgressFn, no_progress
from splat.features.protocols import FeatureSource, ReferenceFeatures

CACHE_DIRNAME = ".graspsplats-features"


def default_cache_dir(dataset_path: str | os.PathLike[str] | None) -> Path:
    """``<dataset>/.graspsplats-features`` next to the data, else the user cache folder."""
    if dataset_path is not None:
        return Path(dataset_path) / CACHE_DIRNAME
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "graspsplats" / "features"


def frame_key(frame: Frame, backend_key: str) -> str:
    """Hex SHA-256 of what a feature source sees in ``frame`` plus the backend's key."""
    h = hashlib.sha256()
    h.update(backend_key.encode())
    rgb = np.ascontiguousarray(frame.rgb)
    h.update(f"rgb{rgb.shape}{rgb.dtype}".encode())
    h.update(rgb.tobytes())
    if frame.labels is not None:
        L = frame.labels
        for a in (L.object_ids, L.part_ids):
            a = np.ascontiguousarray(a)
            h.update(f"ids{a.shape}{a.dtype}".encode())
            h.update(a.tobytes())
        h.update("\0".join((*L.object_names, "|", *L.part_names)).encode())
    return h.hexdigest()


class FeatureCache:
    """Reference features of frames, from ``directory`` when there, else computed and
    stored. ``directory=None`` keeps nothing on disk. ``hits``/``misses`` count views."""

    def __init__(self, directory: str | os.PathLike[str] | None) -> None:
        self.directory = None if directory is None else Path(directory)
        self.hits = 0
        self.misses = 0

    def _load(self, path: Path) -> ReferenceFeatures | None:
        try:
            with np.load(path) as z:
                return ReferenceFeatures.from_numpy({k: z[k] for k in z.files})
        except (OSError, ValueError, KeyError, zipfile.BadZipFile):
            return None  # damaged or from an older layout: recompute

    def _store(self, path: Path, refs: ReferenceFeatures) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex[:8]}.tmp.npz")
        try:
            np.savez(tmp, **refs.to_numpy())
            tmp.replace(path)
        finally:
            if tmp.exists():
                tmp.unlink()

    def get(
        self,
        source: FeatureSource,
        frames: Sequence[Frame],
        progress: ProgressFn = no_progress,
    ) -> list[ReferenceFeatures]:
        """One :class:`ReferenceFeatures` per frame, in order; progress stage "features"."""
        out: list[ReferenceFeatures] = []
        key = source.cache_key()
        for i, frame in enumerate(frames):
            refs = None
            path = None
            if self.directory is not None:
                path = self.directory / f"{frame_key(frame, key)}.npz"
                if path.exists():
                    refs = self._load(path)
            if refs is None:
                self.misses += 1
                # Through the float16 round trip, so a fresh result equals a cached one.
                refs = ReferenceFeatures.from_numpy(source.compute(frame).to_numpy())
                if path is not None:
                    # A read-only data set still builds; it just recomputes next time.
                    with contextlib.suppress(OSError):
                        self._store(path, refs)
            else:
                self.hits += 1
            out.append(refs)
            progress("features", i + 1, len(frames))
        return out
