"""The ``Camera`` protocol and a replay camera over a recorded data set."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

from robot_io.frame import Frame


class NoFrameError(RuntimeError):
    """A camera delivered no frame in time (unplugged, stalled, its stream stopped). A
    reader that can wait, like tracking, holds its state and tries again."""


@runtime_checkable
class Camera(Protocol):
    """Anything that yields posed RGB-D frames: RealSense, the simulator, a recording."""

    name: str

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def read(self) -> Frame: ...

    def __enter__(self) -> Camera: ...

    def __exit__(self, *exc) -> None: ...


class CameraBase:
    """Context-manager plumbing shared by the camera backends."""

    name: str = "camera"

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class ReplayCamera(CameraBase):
    """Plays back the frames of one camera of a recording, in order; raises when done."""

    def __init__(self, frames: Sequence[Frame], name: str | None = None, *, loop: bool = False):
        if name is not None:
            frames = [f for f in frames if f.camera == name]
        if not frames:
            raise ValueError(f"no frames to replay for camera {name!r}")
        self.name = name or frames[0].camera
        self._frames = list(frames)
        self._i = 0
        self._loop = loop

    def read(self) -> Frame:
        if self._i >= len(self._frames):
            if not self._loop:
                raise StopIteration(f"replay of camera {self.name!r} is over")
            self._i = 0
        f = self._frames[self._i]
        self._i += 1
        return f
