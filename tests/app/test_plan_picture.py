"""The picture of an approved plan: framed on the hand's path (the camera's convention
checked by projection), the poses drawn, written as PNG in the run's plans folder by the
engine listener on the fake arm of test_engine_chains."""

from __future__ import annotations

import numpy as np

from app.plan_picture import PictureConfig, PlanPictures, hand_poses
from robot_io.geometry import look_at
from tests.app.test_engine_chains import chain_engine


def _project(T_world_cam: np.ndarray, p_world) -> np.ndarray:  # -> [3] camera x, y, z
    return (np.linalg.inv(T_world_cam) @ np.append(p_world, 1.0))[:3]


def test_the_camera_looks_at_the_target_with_the_world_up_as_image_up() -> None:
    target = np.array([0.5, 0.1, 0.05])
    T = look_at(target + np.array([0.6, 0.3, 0.5]), target)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) > 0  # right-handed
    x, y, z = _project(T, target)
    assert abs(x) < 1e-9 and abs(y) < 1e-9 and z > 0  # on the optical axis, in front
    above = target + np.array([0, 0, 0.1])
    assert _project(T, above)[1] < 0  # world up is image up (OpenCV y down)
    # Straight down: still a proper camera.
    T = look_at(target + np.array([0, 0, 1.0]), target)
    assert _project(T, target)[2] > 0 and abs(np.linalg.det(T[:3, :3]) - 1) < 1e-9


def test_each_approved_plan_gets_its_picture(tmp_path) -> None:
    import cv2

    eng = chain_engine()
    config = PictureConfig(width_px=320, height_px=240)
    pictures = PlanPictures(eng, tmp_path / "plans", config)
    eng.add_listener(pictures)
    try:
        prepared = eng.plan_grasp(0)
        assert eng.execute(prepared.plan_hash).ok
        home = eng.plan_home()
    finally:
        pictures.close()
        eng.close()
    (path,) = pictures.written  # the home plan was shown, never approved: no picture
    assert path == tmp_path / "plans" / f"{prepared.plan_hash[:12]}.png"
    assert not list((tmp_path / "plans").glob(".*"))  # no temporary file left
    assert path.stat().st_mode & 0o777 == 0o644
    img = cv2.imread(str(path))[..., ::-1]
    assert img.shape == (240, 320, 3)
    # The path is drawn through the image's centre (the camera looks at its middle).
    path_px = np.all(np.abs(img.astype(int) - (255, 200, 0)) < 30, axis=-1)
    assert path_px[:, 140:180].sum() > 20
    # The table was rendered: most of the picture is not the background.
    assert (np.abs(img.astype(int) - 31).max(-1) > 20).mean() > 0.3
    poses = hand_poses(home.plan, pictures._joint_fk(home.plan))
    assert [label for label, _ in poses][-1] == "home"  # a joint move, posed by FK
    assert [label for label, _ in hand_poses(prepared.plan)] == [
        "pre-grasp",
        "approach, closes",
        "lift",
    ]
