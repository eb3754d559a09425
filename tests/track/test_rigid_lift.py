"""Kabsch + RANSAC, multi-camera stacking, lifting and the outlier filters."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from track.config import TrackConfig
from track.lift import filter_points, largest_cluster, lift_points
from track.rigid import kabsch, pose_error, ransac_rigid, stack_correspondences


def _se3(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _apply(T, p):
    return p @ T[:3, :3].T + T[:3, 3]


def test_weighted_kabsch_is_exact_without_noise():
    rng = np.random.default_rng(0)
    T = _se3([0.2, -0.4, 1.1], [0.3, -0.1, 0.05])
    src = rng.uniform(-0.05, 0.05, (20, 3))
    w = rng.uniform(0.5, 2.0, 20)
    np.testing.assert_allclose(kabsch(src, _apply(T, src), w), T, atol=1e-9)


def test_ransac_recovers_a_known_motion_despite_outliers():
    rng = np.random.default_rng(1)
    T = _se3([0.0, 0.0, np.radians(35)], [0.08, -0.03, 0.0])
    src = rng.uniform(-0.04, 0.04, (200, 3))
    dst = _apply(T, src) + rng.normal(0, 0.0008, src.shape)
    bad = rng.choice(200, 70, replace=False)  # 35 % outliers: slid onto the table etc.
    dst[bad] = src[bad] + rng.uniform(-0.05, 0.05, (70, 3))
    upd = ransac_rigid(src, dst, iterations=64, threshold_m=0.004, rng=rng)
    dt, dr = pose_error(upd.T, T)
    assert dt < 1e-3 and dr < 0.5
    assert not upd.inliers[bad].any() or upd.inliers[bad].mean() < 0.05
    assert upd.n_inliers >= 125 and upd.residual_m < 0.002


def test_ransac_refuses_degenerate_input():
    assert ransac_rigid(np.zeros((2, 3)), np.zeros((2, 3))) is None
    line = np.linspace(0, 1, 10)[:, None] * np.array([[1.0, 0, 0]])
    assert ransac_rigid(line, line) is None  # collinear: rotation about the line is free


def test_multi_camera_stacking_solves_one_motion():
    rng = np.random.default_rng(2)
    T = _se3([0.1, 0.2, -0.3], [0.02, 0.05, -0.01])
    # Each camera sees a different face of the object; neither alone pins the rotation well.
    face_a = np.c_[rng.uniform(-0.03, 0.03, (40, 2)), np.zeros(40)]
    face_b = np.c_[np.full(30, 0.03), rng.uniform(-0.03, 0.03, (30, 2))]
    src, dst, w, cam = stack_correspondences(
        [(face_a, _apply(T, face_a), None), (face_b, _apply(T, face_b), np.full(30, 2.0))]
    )
    assert src.shape == (70, 3) and cam.tolist() == [0] * 40 + [1] * 30
    assert w[:40].tolist() == [1.0] * 40 and w[40:].tolist() == [2.0] * 30
    np.testing.assert_allclose(ransac_rigid(src, dst, w).T, T, atol=1e-8)
    empty = stack_correspondences([])
    assert empty[0].shape == (0, 3)


def test_lifting_drops_invalid_depth_edges_and_outside_points():
    h, w = 40, 50
    K = np.array([[50.0, 0, 24.5], [0, 50.0, 19.5], [0, 0, 1]])
    depth = np.full((h, w), 0.5, np.float32)
    depth[10, 10] = 0.0  # hole
    depth[:, 30:] = 0.8  # a depth edge at column 30
    T_world_cam = np.eye(4)
    T_world_cam[:3, 3] = [1.0, 0, 0]
    uv = np.array([[20, 20], [10, 10], [29.6, 20], [40, 20], [-3, 5], [np.nan, 1], [49, 39]])
    p, ok = lift_points(uv, depth, K, T_world_cam, TrackConfig())
    assert ok.tolist() == [True, False, False, True, False, False, False]
    np.testing.assert_allclose(p[0], [1.0 + (20 - 24.5) * 0.5 / 50, (20 - 19.5) * 0.5 / 50, 0.5])
    assert np.isnan(p[1]).all()


def test_filter_drops_jumps_and_points_off_the_largest_cluster():
    rng = np.random.default_rng(3)
    obj = rng.normal(0, 0.01, (60, 3))
    stray = rng.normal([0.3, 0, 0], 0.01, (12, 3))  # a smaller group: points on another thing
    p_prev = np.concatenate([obj, stray])
    p_cur = p_prev + 0.01
    p_cur[5] += 0.2  # jumped 20 cm in one step
    valid = np.ones(72, bool)
    valid[7] = False
    keep = filter_points(p_cur, valid, p_prev, TrackConfig())
    assert not keep[5] and not keep[7] and not keep[60:].any()
    assert keep[:60].sum() == 58


def test_largest_cluster_matches_sklearn_dbscan():
    from sklearn.cluster import DBSCAN

    rng = np.random.default_rng(4)
    for _ in range(5):
        p = np.concatenate(
            [
                rng.normal(0, 0.02, (150, 3)),
                rng.normal(0.2, 0.01, (60, 3)),
                rng.uniform(-0.5, 0.5, (30, 3)),
            ]
        )
        labels = DBSCAN(eps=0.03, min_samples=10).fit(p).labels_
        want = labels == np.bincount(labels[labels >= 0]).argmax()
        np.testing.assert_array_equal(largest_cluster(p, 0.03, 10), want)
    assert not largest_cluster(np.zeros((3, 3)), 0.03, 10).any()
