"""Simulated RGB-D cameras behind the :class:`robot_io.camera.Camera` protocol."""

from __future__ import annotations

from robot_io.camera import CameraBase
from robot_io.frame import Frame
from robot_io.sim.world import SimWorld


class SimCamera(CameraBase):
    """One MuJoCo camera of a running :class:`SimWorld`; frames carry their exact pose."""

    def __init__(self, world: SimWorld, name: str, *, labels: bool = True):
        if name not in world.camera_names:
            raise ValueError(
                f"unknown simulated camera {name!r}; cameras: {list(world.camera_names)}"
            )
        self.world = world
        self.name = name
        self.labels = labels

    def read(self) -> Frame:
        return self.world.render(self.name, labels=self.labels)
