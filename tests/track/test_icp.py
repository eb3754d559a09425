"""Pose refinement against the live depth: the damped point-to-plane ICP against open3d's,
what it does where the surface leaves a direction free, and its visibility tests."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_io.frame import Frame
from track.config import IcpConfig, TrackConfig
from track.icp import point_to_plane_icp, point_to_plane_icp_open3d, refine_pose
from track.model import visible_model_points
from track.rigid import transform

CFG = TrackConfig()


def _box_surface(step: float = 0.003) -> np.ndarray:  # [M,3] a 6x6x5 cm box's 5 faces
    g = np.arange(-0.03, 0.03 + 1e-9, step)
    h = np.arange(0.0, 0.05 + 1e-9, step)
    a, b = np.meshgrid(g, g, indexing="ij")
    top = np.stack([a.ravel(), b.ravel(), np.full(a.size, 0.05)], 1)
    a, c = np.meshgrid(g, h, indexing="ij")
    sides = [np.stack([a.ravel(), np.full(a.size, s * 0.03), c.ravel()], 1) for s in (-1, 1)] + [
        np.stack([np.full(a.size, s * 0.03), a.ravel(), c.ravel()], 1) for s in (-1, 1)
    ]
    return np.concatenate([top, *sides]) + np.array([0.5, 0.0, 0.0])


def _motion(deg: float, t: tuple[float, float, float], about: np.ndarray) -> np.ndarray:
    a = math.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[:3, 3] = about - T[:3, :3] @ about + np.array(t)
    return T


def _angle(T: np.ndarray) -> float:
    return math.degrees(math.acos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1)))


def test_recovers_a_small_motion_and_agrees_with_open3d():
    model = _box_surface()
    T = _motion(4.0, (0.004, -0.003, 0.002), model.mean(0))
    live = transform(T, model) + np.random.default_rng(0).normal(0, 3e-4, model.shape)
    T_np, fit, rmse = point_to_plane_icp(model, live, CFG.icp)
    T_o3d, fit_o3d, _ = point_to_plane_icp_open3d(model, live, CFG.icp)
    for est in (T_np, T_o3d):
        assert _angle(est @ np.linalg.inv(T)) < 0.3
        c = model.mean(0)
        assert np.linalg.norm(transform(est, c[None]) - transform(T, c[None])) < 1e-3
    assert fit > 0.9 and fit_o3d > 0.9 and rmse < 2e-3


def test_damping_keeps_the_prediction_where_the_surface_is_flat_and_tracks_pin_it():
    g = np.arange(-0.05, 0.05 + 1e-9, 0.004)
    a, b = np.meshgrid(g, g, indexing="ij")
    plane = np.stack([a.ravel(), b.ravel(), np.zeros(a.size)], 1)
    # The live plane is 3 mm higher and shifted 5 mm along x: depth sees only the height.
    live = plane + np.array([0.005, 0.0, 0.003])
    T, _, _ = point_to_plane_icp(plane, live, CFG.icp)
    assert abs(T[2, 3] - 0.003) < 3e-4
    assert np.linalg.norm(T[:2, 3]) < 5e-4, "slid in the plane the depth leaves free"
    # Tracked correspondences carry the in-plane shift.
    anchors = (plane[::7], plane[::7] + np.array([0.005, 0.0, 0.003]))
    T, _, _ = point_to_plane_icp(plane, live, CFG.icp, anchors)
    np.testing.assert_allclose(T[:3, 3], [0.005, 0.0, 0.003], atol=3e-4)


def _camera_frame(depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray) -> Frame:
    h, w = depth.shape
    return Frame(np.zeros((h, w, 3), np.uint8), depth.astype(np.float32), K, T_world_cam)


def _render_depth(p: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, w: int, h: int):
    """Nearest-point depth image of a dense cloud (a stand-in for the sensor)."""
    from robot_io.geometry import project_points

    u, v, z, ok = project_points(p, K, T_world_cam, w, h)
    d = np.full(h * w, np.inf)
    np.minimum.at(d, v[ok] * w + u[ok], z[ok])
    d[~np.isfinite(d)] = 0
    import cv2

    d = d.reshape(h, w).astype(np.float32)
    return np.where(d > 0, d, cv2.dilate(d, np.ones((3, 3), np.uint8)))


def _looking_down_x() -> tuple[np.ndarray, np.ndarray]:
    from robot_io.geometry import look_at

    K = np.array([[300.0, 0, 79.5], [0, 300.0, 59.5], [0, 0, 1]])
    return K, look_at(np.array([0.0, 0.0, 0.025]), np.array([0.5, 0.0, 0.025]))


def test_visible_points_drop_the_far_side_and_what_an_occluder_hides():
    model = _box_surface(0.002)
    K, T_wc = _looking_down_x()
    frame = _camera_frame(_render_depth(model, K, T_wc, 160, 120), K, T_wc)
    vis, _, _ = visible_model_points(model, frame, CFG)
    near_face = np.isclose(model[:, 0], 0.47) & (model[:, 2] < 0.05)
    far_face = np.isclose(model[:, 0], 0.53)
    assert vis[near_face].mean() > 0.9 and not vis[far_face].any()
    # A wall at 0.40 m in front of the lower half hides it.
    depth = frame.depth.copy()
    depth[60:, :] = np.minimum(depth[60:, :], 0.40)
    vis2, _, v = visible_model_points(model, _camera_frame(depth, K, T_wc), CFG)
    low = near_face & (v >= 62)
    assert low.any() and not vis2[low].any() and vis2[near_face & (v < 58)].mean() > 0.9


def test_refine_pose_corrects_a_wrong_prediction_and_refuses_a_big_one():
    model = _box_surface(0.002)
    K, T_wc = _looking_down_x()
    # A second, oblique camera sees the top and a side too (one face alone fixes little).
    from robot_io.geometry import look_at

    T_wc2 = look_at(np.array([0.3, 0.25, 0.3]), np.array([0.5, 0.0, 0.02]))
    T_true = _motion(6.0, (0.0, 0.01, 0.0), model.mean(0))
    live = transform(T_true, model)
    frames = [_camera_frame(_render_depth(live, K, T, 160, 120), K, T) for T in (T_wc, T_wc2)]
    T_pred = _motion(2.0, (0.0, 0.008, 0.0), model.mean(0))  # 4° and 2 mm short
    r = refine_pose(model, T_pred, frames, CFG)
    assert r.accepted, r.reason
    assert _angle(r.T @ np.linalg.inv(T_true)) < 1.0
    c = model.mean(0)[None]
    assert np.linalg.norm(transform(r.T, c) - transform(T_true, c)) < 1.5e-3
    tight = TrackConfig(icp=IcpConfig(max_correction_deg=1.0))
    r = refine_pose(model, T_pred, frames, tight)
    assert not r.accepted and "correction" in r.reason
    np.testing.assert_array_equal(r.T, T_pred)
    empty = [_camera_frame(np.zeros((120, 160)), K, T_wc)]
    r = refine_pose(model, T_pred, empty, CFG)
    assert not r.accepted and "too few" in r.reason


def test_config_rejects_bad_icp_values():
    with pytest.raises(ValueError, match=r"IcpConfig: .*max_points=3"):
        TrackConfig(icp=IcpConfig(max_points=3))
