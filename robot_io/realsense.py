"""RealSense RGB-D cameras (pyrealsense2) behind the :class:`robot_io.camera.Camera` protocol.

Depth is aligned to colour, so ``Frame.K`` is the colour stream's intrinsics and depth is in
metres (the device's depth scale read at start). Several cameras are told apart by serial
number. The camera's pose comes from a calibration (``robot_io.calibration``): a fixed
``T_world_cam``, or for a wrist camera a callable that returns the current one.
pyrealsense2 is imported only when a camera starts.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from robot_io.camera import CameraBase, NoFrameError
from robot_io.frame import Frame


@dataclass(frozen=True)
class RealSenseConfig:
    """Stream settings; defaults are the D435's native 640x480 at 30 Hz."""

    width: int = 640  # colour and depth width [px]
    height: int = 480  # [px]
    fps: int = 30  # frame rate [Hz]
    timeout_ms: int = 5000  # wait this long for a frame before giving up [ms]
    warmup_frames: int = 15  # frames dropped at start while auto-exposure settles


class RealSenseError(RuntimeError):
    """No device, a wrong serial number, or a stream that stopped."""


class RealSenseNoFrameError(RealSenseError, NoFrameError):
    """The stream delivered no frame within ``timeout_ms``."""


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise RealSenseError(
            "pyrealsense2 is not installed; install the 'realsense' extra "
            "(pip install 'graspsplats[realsense]')"
        ) from e
    return rs


def list_serials() -> list[str]:
    """Serial numbers of the connected RealSense devices."""
    rs = _rs()
    return [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]


def intrinsics_to_K(intr) -> np.ndarray:
    """``K`` [3, 3] from an ``rs2_intrinsics``-like object (fx, fy, ppx, ppy)."""
    return np.array(
        [[intr.fx, 0.0, intr.ppx], [0.0, intr.fy, intr.ppy], [0.0, 0.0, 1.0]], dtype=np.float64
    )


def distortion_of(intr) -> np.ndarray:
    """The 5 distortion coefficients [5] of an ``rs2_intrinsics``-like object."""
    return np.asarray(list(intr.coeffs)[:5], dtype=np.float64)


class RealSenseCamera(CameraBase):
    """One RealSense, colour + depth aligned to colour, posed by a calibration."""

    def __init__(
        self,
        name: str,
        serial: str | None = None,
        *,
        T_world_cam: np.ndarray | Callable[[], np.ndarray] | None = None,
        config: RealSenseConfig = RealSenseConfig(),
    ):
        self.name = name
        self.serial = serial
        self.config = config
        self._pose = T_world_cam
        self._pipeline = None
        self._align = None
        self.K: np.ndarray | None = None
        self.dist: np.ndarray | None = None
        self.depth_scale_m: float | None = None

    def start(self) -> None:
        if self._pipeline is not None:
            return
        rs = _rs()
        serials = list_serials()
        if not serials:
            raise RealSenseError(
                f"camera {self.name!r}: no RealSense device is connected (pyrealsense2 found "
                "none); plug one in over USB 3, or use the simulated cameras"
            )
        if self.serial is not None and self.serial not in serials:
            raise RealSenseError(
                f"camera {self.name!r}: no RealSense with serial {self.serial}; "
                f"connected: {serials}"
            )
        cfg = self.config
        rs_cfg = rs.config()
        if self.serial is not None:
            rs_cfg.enable_device(self.serial)
        rs_cfg.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
        rs_cfg.enable_stream(rs.stream.depth, cfg.width, cfg.height, rs.format.z16, cfg.fps)
        pipeline = rs.pipeline()
        profile = pipeline.start(rs_cfg)
        self.depth_scale_m = float(profile.get_device().first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self.K, self.dist = intrinsics_to_K(intr), distortion_of(intr)
        self._align = rs.align(rs.stream.color)
        self._pipeline = pipeline
        for _ in range(cfg.warmup_frames):
            pipeline.wait_for_frames(cfg.timeout_ms)

    def stop(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None

    def _T_world_cam(self) -> np.ndarray:
        if self._pose is None:
            return np.eye(4)
        return np.asarray(self._pose() if callable(self._pose) else self._pose, np.float64)

    def read(self) -> Frame:
        if self._pipeline is None:
            raise RealSenseError(f"camera {self.name!r} is not started; call start() first")
        try:
            frames = self._pipeline.wait_for_frames(self.config.timeout_ms)
        except RuntimeError as e:
            raise RealSenseNoFrameError(f"camera {self.name!r}: no frame ({e})") from e
        aligned = self._align.process(frames)
        color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
        return frame_from_arrays(
            np.asanyarray(color.get_data()),
            np.asanyarray(depth.get_data()),
            self.depth_scale_m,
            self.K,
            self._T_world_cam(),
            stamp=time.time(),
            camera=self.name,
        )


def frame_from_arrays(
    rgb: np.ndarray,  # [H, W, 3] uint8
    depth_units: np.ndarray,  # [H, W] uint16 device units (0 = invalid)
    depth_scale_m: float,  # metres per unit
    K: np.ndarray,  # [3, 3]
    T_world_cam: np.ndarray,  # [4, 4]
    *,
    stamp: float = 0.0,
    camera: str = "realsense",
) -> Frame:
    """A :class:`Frame` from one aligned RealSense colour/depth pair."""
    depth = np.asarray(depth_units).astype(np.float32) * np.float32(depth_scale_m)
    return Frame(
        rgb=np.ascontiguousarray(rgb, dtype=np.uint8),
        depth=depth,
        K=np.asarray(K, np.float64),
        T_world_cam=np.asarray(T_world_cam, np.float64),
        stamp=stamp,
        camera=camera,
    )
