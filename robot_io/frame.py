"""The posed RGB-D frame: the one value every camera, data set and simulator produces."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Labels:
    """Per-pixel ground truth from the simulator.

    ``object_ids`` and ``part_ids`` index into ``object_names`` / ``part_names``;
    id 0 is reserved for "background" (no object / no part).
    """

    object_ids: np.ndarray  # [H, W] int32
    part_ids: np.ndarray  # [H, W] int32
    object_names: tuple[str, ...]  # object_names[0] == "background"
    part_names: tuple[str, ...]  # part_names[0] == "background"; "mug/handle" style


@dataclass(frozen=True)
class Frame:
    """One posed RGB-D image.

    Camera model: pinhole, OpenCV axes (x right, y down, z forward); ``K`` maps camera
    coordinates to pixels; ``T_world_cam`` maps camera coordinates to world coordinates.
    """

    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32 [m], 0 = invalid
    K: np.ndarray  # [3, 3] float64
    T_world_cam: np.ndarray  # [4, 4] float64
    stamp: float = 0.0  # [s]
    camera: str = "camera"
    labels: Labels | None = field(default=None, compare=False)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])
