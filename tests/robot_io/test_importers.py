"""Importers: 7-Scenes sequences, single RGB-D frames (GraspNet) and ``load_any``.

Real sensor data is read from ``../shared/data`` beside the repository (or
``$GRASPSPLATS_SHARED_DATA``) and the tests that need it skip when it is absent.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from robot_io.dataset import save_dataset
from robot_io.geometry import backproject, is_rigid
from robot_io.importers import import_7scenes, import_rgbd_frame, load_any
from robot_io.validate import DatasetError

SHARED = Path(
    os.environ.get(
        "GRASPSPLATS_SHARED_DATA",
        Path(__file__).resolve().parents[2].parent / "shared" / "data",
    )
)


def shared(name: str) -> Path:
    p = SHARED / name
    if not p.is_dir():
        pytest.skip(f"real data {p} not present")
    return p


# --- 7-Scenes (real) --------------------------------------------------------------------


def test_7scenes_stride_shapes_and_invalid_depth() -> None:
    root = shared("7scenes_redkitchen_a")
    d = import_7scenes(root, stride=20, max_frames=3)
    assert len(d) == 3
    assert d.meta["frame_numbers"] == [0, 40, 80]  # files hold every 2nd frame
    assert d.cameras == ["kinect"]
    np.testing.assert_allclose(d[0].K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    raw = cv2.imread(str(root / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
    for f in d:
        assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
        assert is_rigid(f.T_world_cam, atol=1e-3)
        valid = f.depth[f.depth > 0]
        assert 0.3 < np.median(valid) < 5.0 and valid.max() < 10.0
    assert np.all(d[0].depth[raw == 65535] == 0)
    assert np.allclose(d[0].depth[(raw > 0) & (raw < 65535)], raw[(raw > 0) & (raw < 65535)] / 1000)
    assert d[1].stamp == pytest.approx(40 / 30)
    colour = cv2.cvtColor(cv2.imread(str(root / "frame-000000.color.jpg")), cv2.COLOR_BGR2RGB)
    assert np.array_equal(d[0].rgb, colour)  # RGB order, not OpenCV's BGR


def _reprojection_error(a, b, T_world_a: np.ndarray, T_world_b: np.ndarray) -> float:
    """Median |z| mismatch [m] of frame a's points seen in frame b's depth."""
    p_world, _ = backproject(a.depth, a.K, T_world_a, stride=4)
    T_b_world = np.linalg.inv(T_world_b)
    p_b = p_world @ T_b_world[:3, :3].T + T_b_world[:3, 3]
    p_b = p_b[p_b[:, 2] > 0.1]
    uv = p_b @ b.K.T
    u = np.round(uv[:, 0] / uv[:, 2]).astype(int)
    v = np.round(uv[:, 1] / uv[:, 2]).astype(int)
    inside = (u >= 0) & (u < b.width) & (v >= 0) & (v < b.height)
    z_seen = b.depth[v[inside], u[inside]]
    ok = z_seen > 0
    assert ok.sum() > 1000, "frames should overlap"
    return float(np.median(np.abs(z_seen[ok] - p_b[inside][ok, 2])))


def test_7scenes_poses_make_two_views_agree() -> None:
    d = import_7scenes(shared("7scenes_redkitchen_a"), stride=15, max_frames=2)  # frames 0, 30
    a, b = d
    err = _reprojection_error(a, b, a.T_world_cam, b.T_world_cam)
    err_identity = _reprojection_error(a, b, np.eye(4), np.eye(4))
    assert err < 0.03
    assert err < 0.5 * err_identity


def test_7scenes_depth_trunc_and_round_trip(tmp_path: Path) -> None:
    root = shared("7scenes_redkitchen_a")
    d = import_7scenes(root, stride=50, max_frames=2, depth_trunc_m=1.5)
    assert all(f.depth.max() <= 1.5 for f in d)
    out = save_dataset(d, tmp_path / "kitchen", meta=d.meta)
    back = load_any(out)
    assert back.meta["source"] == "7scenes"
    for a, b in zip(d, back, strict=True):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
        assert np.array_equal(a.T_world_cam, b.T_world_cam) and np.array_equal(a.K, b.K)


def test_load_any_dispatches_to_7scenes() -> None:
    d = load_any(shared("7scenes_redkitchen_a"), stride=75)
    assert d.meta["frame_numbers"] == [0, 150]


# --- GraspNet single frame (real) -------------------------------------------------------

GRASPNET_K = [[631.549, 0, 638.435], [0, 631.208, 366.499], [0, 0, 1]]


def test_graspnet_frame_from_meta_mat() -> None:
    root = shared("graspnet_example")
    d = import_rgbd_frame(root / "color.png", root / "depth.png", meta_mat=root / "meta.mat")
    (f,) = d
    assert d.depth_scale == pytest.approx(0.001)  # factor_depth = 1000
    np.testing.assert_allclose(f.K, GRASPNET_K, atol=1e-3)
    assert f.rgb.shape == (720, 1280, 3) and f.depth.shape == (720, 1280)
    # No pose in the data: the frame is levelled, +z up from the table, z = 0 on it.
    assert d.meta["pose"] == "levelled on the dominant plane" and is_rigid(f.T_world_cam)
    p_world, _ = backproject(f.depth, f.K, f.T_world_cam, stride=8)
    assert abs(np.median(p_world[:, 2])) < 0.01  # most of the view is the table
    assert 0.35 < f.T_world_cam[2, 3] < 0.55  # the camera ~0.45 m above it, looking down
    assert f.T_world_cam[:3, 2] @ [0, 0, 1] < -0.9
    valid = f.depth[f.depth > 0]
    assert 0.3 < np.median(valid) < 1.5
    bgr = cv2.imread(str(root / "color.png"))
    assert np.array_equal(f.rgb, bgr[..., ::-1])


def test_graspnet_frame_with_K_from_json_and_txt(tmp_path: Path) -> None:
    root = shared("graspnet_example")
    js = tmp_path / "intrinsics.json"
    js.write_text(json.dumps({"fx": 631.549, "fy": 631.208, "cx": 638.435, "cy": 366.499}))
    txt = tmp_path / "K.txt"
    np.savetxt(txt, np.array(GRASPNET_K))
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    for k in (js, txt, np.array(GRASPNET_K)):
        (f,) = import_rgbd_frame(root / "color.png", root / "depth.png", K=k, T_world_cam=T)
        np.testing.assert_allclose(f.K, GRASPNET_K)
        assert np.array_equal(f.T_world_cam, T)


def test_graspnet_wrong_depth_scale_is_caught() -> None:
    root = shared("graspnet_example")
    with pytest.raises(DatasetError, match=r"depth.png.*try depth_scale = 0.001"):
        import_rgbd_frame(
            root / "color.png", root / "depth.png", K=np.array(GRASPNET_K), depth_scale=1.0
        )


def test_load_any_dispatches_to_rgbd_frame() -> None:
    d = load_any(shared("graspnet_example"))
    assert len(d) == 1 and d.meta["source"] == "rgbd_frame"
    np.testing.assert_allclose(d[0].K, GRASPNET_K, atol=1e-3)


# --- synthetic folders: layouts and errors (no real data needed) ------------------------


def _tiny_7scenes(root: Path, n: int = 4) -> Path:
    root.mkdir()
    rng = np.random.default_rng(0)
    np.savetxt(root / "camera-intrinsics.txt", [[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]])
    for i in range(n):
        stem = root / f"frame-{2 * i:06d}"
        cv2.imwrite(f"{stem}.color.jpg", rng.integers(0, 255, (12, 16, 3), dtype=np.uint8))
        depth = rng.integers(500, 1500, (12, 16)).astype(np.uint16)
        depth[0, :4] = 65535
        cv2.imwrite(f"{stem}.depth.png", depth)
        T = np.eye(4)
        T[0, 3] = 0.01 * i
        np.savetxt(f"{stem}.pose.txt", T)
    return root


def test_tiny_7scenes_folder(tmp_path: Path) -> None:
    d = load_any(_tiny_7scenes(tmp_path / "seq"), max_frames=3)
    assert len(d) == 3 and d.meta["frame_numbers"] == [0, 2, 4]
    assert np.all(d[0].depth[0, :4] == 0)
    assert d[2].T_world_cam[0, 3] == pytest.approx(0.02)


def test_load_any_truncates_depth_of_a_saved_set(tmp_path: Path) -> None:
    out = save_dataset(load_any(_tiny_7scenes(tmp_path / "seq")), tmp_path / "set")
    full, cut = load_any(out), load_any(out, depth_trunc_m=1.0)
    assert full[0].depth.max() > 1.0 >= cut[0].depth.max()
    assert cut[0].depth.dtype == np.float32
    near = full[0].depth <= 1.0
    assert np.array_equal(cut[0].depth[near], full[0].depth[near])


def test_7scenes_errors(tmp_path: Path) -> None:
    root = _tiny_7scenes(tmp_path / "seq")
    (root / "frame-000002.pose.txt").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DatasetError, match=r"frame-000002.pose.txt: holds 6 numbers, expected 16"):
        import_7scenes(root)
    np.savetxt(root / "frame-000002.pose.txt", np.diag([2.0, 1, 1, 1]))
    with pytest.raises(DatasetError, match=r"frame-000002.pose.txt.*not orthonormal"):
        import_7scenes(root)
    np.savetxt(root / "frame-000002.pose.txt", np.eye(4))
    cv2.imwrite(str(root / "frame-000004.depth.png"), np.ones((10, 16), np.uint16))
    with pytest.raises(DatasetError, match=r"frame-000004.depth.png: depth is 16x10"):
        import_7scenes(root)
    (root / "frame-000004.depth.png").unlink()
    with pytest.raises(DatasetError, match=r"frame-000004.depth.png: file missing"):
        import_7scenes(root)
    (root / "camera-intrinsics.txt").unlink()
    with pytest.raises(DatasetError, match=r"camera-intrinsics.txt: missing.*K="):
        import_7scenes(root, max_frames=1)
    assert len(import_7scenes(root, max_frames=1, K=np.diag([20.0, 20.0, 1.0]))) == 1


def test_rgbd_frame_needs_intrinsics(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "color.png"), np.zeros((4, 6, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "depth.png"), np.full((4, 6), 800, np.uint16))
    with pytest.raises(DatasetError, match="no intrinsics given"):
        import_rgbd_frame(tmp_path / "color.png", tmp_path / "depth.png")
    with pytest.raises(DatasetError, match=r"no intrinsics; add one of meta\.mat"):
        load_any(tmp_path)
    (tmp_path / "K.txt").write_text("10 10 3 2\n")
    (f,) = load_any(tmp_path)
    assert f.K[0, 0] == 10 and f.K[1, 2] == 2 and f.depth[0, 0] == pytest.approx(0.8)


def test_load_any_lists_what_it_looked_for(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(DatasetError) as info:
        load_any(tmp_path)
    msg = str(info.value)
    for looked_for in ("dataset.json", "frame-NNNNNN.pose.txt", "color.png", "depth.png"):
        assert looked_for in msg
    with pytest.raises(DatasetError, match="no such folder"):
        load_any(tmp_path / "absent")


def test_reproject_depth_registers_a_plane_into_another_camera():
    from robot_io.geometry import reproject_depth

    K_d = np.array([[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]])
    K_c = np.array([[525.0, 0, 320], [0, 525.0, 240], [0, 0, 1]])
    T_d_c = np.eye(4)
    T_d_c[0, 3] = 0.025
    depth = np.full((480, 640), 1.2, np.float32)
    out = reproject_depth(depth, K_d, K_c, T_d_c)
    # A fronto-parallel plane stays at the same depth; the shorter focal length shrinks it.
    assert np.allclose(out[out > 0], 1.2, atol=1e-6)
    assert out[240, 320] == pytest.approx(1.2)
    # The image covers (525/585)² of the frame; the 2.5 cm baseline shifts it by ~11 px.
    valid = out > 0
    assert abs(valid.mean() - (525 / 585) ** 2) < 0.03
    cols = np.nonzero(valid.any(axis=0))[0]
    assert (cols.min() + cols.max()) / 2 == pytest.approx(320 - 525 * 0.025 / 1.2, abs=1.5)


def test_7scenes_kinect_v1_colour_model() -> None:
    root = shared("7scenes_redkitchen_a")
    reg = import_7scenes(root, max_frames=2)
    kin = import_7scenes(root, max_frames=2, color="kinect-v1")
    f0, f1 = reg.frames[0], kin.frames[0]
    assert f1.K[0, 0] == 525.0 and f0.K[0, 0] == 585.0
    assert np.allclose(f1.T_world_cam[:3, 3] - f0.T_world_cam[:3, 3], 0.025 * f0.T_world_cam[:3, 0])
    assert (f1.depth > 0).mean() > 0.6
    assert abs(np.median(f1.depth[f1.depth > 0]) - np.median(f0.depth[f0.depth > 0])) < 0.05
    with pytest.raises(DatasetError, match="color"):
        import_7scenes(root, max_frames=1, color="sepia")
