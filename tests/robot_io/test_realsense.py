"""RealSense backend, without a device: conversions and a clear error when none is there."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from robot_io.realsense import (
    RealSenseCamera,
    RealSenseError,
    distortion_of,
    frame_from_arrays,
    intrinsics_to_K,
)


def test_intrinsics_become_K_and_distortion():
    intr = SimpleNamespace(fx=615.2, fy=614.8, ppx=321.5, ppy=239.0, coeffs=[0.1, -0.2, 0, 0, 0.01])
    K = intrinsics_to_K(intr)
    np.testing.assert_allclose(K, [[615.2, 0, 321.5], [0, 614.8, 239.0], [0, 0, 1]])
    np.testing.assert_allclose(distortion_of(intr), [0.1, -0.2, 0, 0, 0.01])


def test_depth_units_become_metres():
    rgb = np.zeros((4, 5, 3), np.uint8)
    units = np.full((4, 5), 1000, np.uint16)
    units[0, 0] = 0
    f = frame_from_arrays(rgb, units, 0.001, np.eye(3), np.eye(4), camera="left")
    assert f.depth.dtype == np.float32 and f.depth[1, 1] == pytest.approx(1.0)
    assert f.depth[0, 0] == 0 and f.camera == "left"


def test_no_device_is_a_clear_error():
    pytest.importorskip("pyrealsense2")
    import pyrealsense2 as rs

    if len(rs.context().query_devices()) > 0:
        pytest.skip("a RealSense is connected")
    cam = RealSenseCamera("left", serial="123")
    with pytest.raises(RealSenseError, match="no RealSense device is connected"):
        cam.start()
    with pytest.raises(RealSenseError, match="not started"):
        cam.read()
