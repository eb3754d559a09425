"""The simulated FR3 tabletop: rendering geometry, labels, franky motions, perturbations."""

from __future__ import annotations

import os

import numpy as np
import pytest

from robot_io.geometry import backproject
from robot_io.sim.objects import sizes_of
from robot_io.sim.spec import ObjectSpec, SceneSpec

pytestmark = pytest.mark.sim

SPEC = SceneSpec(
    name="test-table",
    objects=(
        ObjectSpec("toy_block", "block", xy_m=(0.52, -0.12), yaw_deg=25.0),
        ObjectSpec("mug", "mug", xy_m=(0.45, 0.15), yaw_deg=-40.0),
        ObjectSpec("screwdriver", "screwdriver", xy_m=(0.62, 0.08), yaw_deg=70.0),
        ObjectSpec("cabinet", "drawer", xy_m=(0.62, -0.42), yaw_deg=180.0),
    ),
)


@pytest.fixture(scope="module")
def world():
    from robot_io.sim.world import SimWorld

    with SimWorld(SPEC) as w:
        yield w


def _points_of(frame, object_name: str) -> np.ndarray:
    names = frame.labels.object_names
    p, uv = backproject(frame.depth, frame.K, frame.T_world_cam)
    ids = frame.labels.object_ids[uv[:, 1], uv[:, 0]]
    return p[ids == names.index(object_name)]


def _box_surface_distance(p_obj: np.ndarray, center: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Unsigned distance [M] from points to the surface of an axis-aligned box."""
    q = np.abs(p_obj - center) - half
    outside = np.linalg.norm(np.maximum(q, 0), axis=1)
    inside = np.minimum(q.max(axis=1), 0)
    return np.abs(outside + inside)


def _block_box(world):
    s = sizes_of("toy_block", {})
    half = np.array([s["size_x_m"], s["size_y_m"], s["size_z_m"]]) / 2
    return np.array([0, 0, half[2]]), half


def _block_points_in_object_frame(world, frame):
    T = world.object_pose("block")
    p = _points_of(frame, "block")
    p_obj = (p - T[:3, 3]) @ T[:3, :3]
    body = frame.labels.part_names.index("block/body")
    # Keep only body pixels: the studs on top are not part of the box.
    pp, uv = backproject(frame.depth, frame.K, frame.T_world_cam)
    part = frame.labels.part_ids[uv[:, 1], uv[:, 0]]
    return ((pp[part == body] - T[:3, 3]) @ T[:3, :3]), p_obj


def test_table_top_is_at_its_true_height(world):
    for cam in world.camera_names:
        f = world.render(cam)
        z = _points_of(f, "table")[:, 2]
        assert len(z) > 5000, cam
        assert abs(np.median(z) - SPEC.table.height_m) < 0.002, cam
        assert np.percentile(np.abs(z - SPEC.table.height_m), 95) < 0.002, cam


def test_objects_are_where_the_physics_says(world):
    center, half = _block_box(world)
    for cam in ("left", "right"):
        f = world.render(cam)
        body, _ = _block_points_in_object_frame(world, f)
        assert len(body) > 200, cam
        d = _box_surface_distance(body, center, half)
        # Every labelled pixel lies on the true box surface: position and scale are right.
        assert np.percentile(d, 99) < 0.003, (cam, np.percentile(d, 99))
        top = body[body[:, 2] > 2 * half[2] - 0.002]
        assert len(top) > 50
        # The top face spans the true footprint: a shifted object would stick out of it.
        lo, hi = top[:, :2].min(axis=0), top[:, :2].max(axis=0)
        assert np.all(lo > -half[:2] - 0.003) and np.all(hi < half[:2] + 0.003)
        assert np.all(hi - lo > 1.6 * half[:2])


def test_mug_points_lie_on_the_true_mug(world):
    s = sizes_of("mug", {})
    r, h, w = s["radius_m"], s["height_m"], s["wall_m"]
    T = world.object_pose("mug")
    for cam in ("left", "right"):
        f = world.render(cam)
        pp, uv = backproject(f.depth, f.K, f.T_world_cam)
        part = f.labels.part_ids[uv[:, 1], uv[:, 0]]
        body = pp[part == f.labels.part_names.index("mug/body")]
        assert len(body) > 200, cam
        q = (body - T[:3, 3]) @ T[:3, :3]
        rho = np.hypot(q[:, 0], q[:, 1])
        # Distance to the nearest surface of the (18-sided) cup: outer wall, inner wall, rim,
        # inside bottom.
        d = np.min(
            np.stack(
                [np.abs(rho - r), np.abs(rho - (r - w)), np.abs(q[:, 2] - h), np.abs(q[:, 2] - w)]
            ),
            axis=0,
        )
        assert np.percentile(d, 99) < 0.003, (cam, np.percentile(d, 99))
        handle = pp[part == f.labels.part_names.index("mug/handle")]
        hq = (handle - T[:3, 3]) @ T[:3, :3]
        # The handle sticks out along the mug's local +x.
        assert len(hq) > 20 and np.all(hq[:, 0] > r - w - 0.003)


def test_labels_match_objects_and_parts(world):
    f = world.render("left")
    lab = f.labels
    assert lab.object_ids.shape == f.depth.shape == lab.part_ids.shape
    seen = {lab.object_names[i] for i in np.unique(lab.object_ids)}
    assert {"table", "robot", "block", "mug", "screwdriver", "drawer"} <= seen
    # Each part id belongs to the object id at the same pixel.
    for pid in np.unique(lab.part_ids):
        if pid == 0:
            continue
        obj = lab.part_names[pid].split("/")[0]
        objs = np.unique(lab.object_ids[lab.part_ids == pid])
        assert [lab.object_names[o] for o in objs] == [obj]
    assert "mug/handle" in {lab.part_names[i] for i in np.unique(lab.part_ids)}
    # Pixels with no geometry have no depth and no label.
    assert np.all(lab.object_ids[f.depth == 0] == 0)


def test_franky_moves_the_simulated_arm_to_a_target(world):
    from robot_io.franky_robot import FrankyRobot, RobotConfig

    robot = FrankyRobot(RobotConfig(hostname=world.hostname, relative_dynamics_factor=0.3))
    start = robot.state()
    target = start.T_base_ee.copy()
    target[:3, 3] += [-0.08, 0.12, -0.1]
    robot.move(target)
    world.wait_sim(0.2)
    T_world_ee = world.ee_pose()  # ground truth from the physics, not franky's estimate
    err = np.linalg.norm(T_world_ee[:3, 3] - (world.T_world_base @ target)[:3, 3])
    assert err < 0.005, err
    rot_err = np.degrees(
        np.arccos(np.clip((np.trace(T_world_ee[:3, :3].T @ target[:3, :3]) - 1) / 2, -1, 1))
    )
    assert rot_err < 1.0
    robot.move_joints(start.q)
    world.wait_sim(0.2)
    assert np.allclose(world.joint_positions()[:7], start.q, atol=0.01)
    with pytest.raises(ValueError, match="rigid"):
        robot.move(np.diag([2.0, 1, 1, 1]))


def test_franky_leaves_the_callers_scheduling_alone(world):
    """libfranka promotes the thread that connects and moves to SCHED_FIFO 99 wherever it
    may (as root); without real-time (loopback) the caller must get its policy back, and a
    process it starts must not inherit a real-time policy (a browser started after a scan
    ran at FIFO 99 and starved the machine)."""
    import subprocess
    import sys
    import threading

    from robot_io.franky_robot import FrankyRobot, RobotConfig

    seen: dict = {}

    def drive() -> None:  # a fresh thread: its policy is the default, whatever ran before
        seen["before"] = os.sched_getscheduler(0)
        robot = FrankyRobot(RobotConfig(hostname=world.hostname, relative_dynamics_factor=0.3))
        seen["connected"] = os.sched_getscheduler(0)
        target = robot.state().T_base_ee.copy()
        target[2, 3] -= 0.02
        robot.move(target)
        seen["moved"] = os.sched_getscheduler(0)
        child = "import os; print(os.sched_getscheduler(0))"
        out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True)
        seen["child"] = int(out.stdout)

    t = threading.Thread(target=drive)
    t.start()
    t.join(60)
    assert seen == {
        "before": os.SCHED_OTHER,
        "connected": os.SCHED_OTHER,
        "moved": os.SCHED_OTHER,
        "child": os.SCHED_OTHER,
    }, seen


def test_perturb_moves_an_object_and_the_next_render_shows_it(world):
    center, half = _block_box(world)
    before = world.object_pose("block")
    f0 = world.render("left")
    push = np.eye(4)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    push[:2, :2] = [[c, -s], [s, c]]
    push[:3, 3] = [0.0, 0.08, 0.0]
    new = world.perturb("block", push)
    world.wait_sim(0.3)
    after = world.object_pose("block")
    assert np.allclose(after[:3, 3], before[:3, 3] + [0, 0.08, 0], atol=0.003)
    assert np.allclose(after[:3, :3], new[:3, :3], atol=0.01)
    f1 = world.render("left")
    body, _ = _block_points_in_object_frame(world, f1)
    assert np.percentile(_box_surface_distance(body, center, half), 99) < 0.003
    p0, p1 = _points_of(f0, "block"), _points_of(f1, "block")
    assert np.linalg.norm(p1.mean(0)[:2] - p0.mean(0)[:2]) > 0.05
    with pytest.raises(ValueError, match="fixed"):
        world.perturb("drawer", push)


def test_drawer_slides_open(world):
    f0 = world.render("left")
    world.set_drawer("drawer", 0.12)
    world.wait_sim(0.05)
    assert world.drawer_opening("drawer") == pytest.approx(0.12, abs=0.01)
    f1 = world.render("left")
    front = f0.labels.part_names.index("drawer/front")

    def front_x(f):
        p, uv = backproject(f.depth, f.K, f.T_world_cam)
        return p[f.labels.part_ids[uv[:, 1], uv[:, 0]] == front][:, 0].mean()

    # The cabinet faces the robot (-x): opening moves the front towards it.
    assert front_x(f0) - front_x(f1) == pytest.approx(0.12, abs=0.015)
    world.set_drawer("drawer", 0.0)


def test_one_render_gives_the_depth_of_mujocos_depth_mode(world):
    """The colour pass's depth buffer, read beside it, is the depth the second pass renders."""
    import mujoco

    from robot_io.sim.world import _depth_pass, _rgb_and_depth

    world.render("left", labels=False)  # starts the render thread
    m, rd = world.model, world._render_data

    def both(r):
        cid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "left")
        r.update_scene(rd, camera=cid)
        rgb_ref = r.render().copy()
        depth_ref = _depth_pass(r, rd, cid)
        r.update_scene(rd, camera=cid)
        rgb, depth = _rgb_and_depth(r, m)
        return rgb_ref, depth_ref, rgb, depth

    # The render data is the last frame's state, so both passes see the same scene.
    rgb_ref, depth_ref, rgb, depth = world._render_worker.call(both)
    np.testing.assert_array_equal(rgb, rgb_ref)
    near = depth_ref < 5.0  # the table and objects; beyond is floor and sky
    assert near.sum() > 0.5 * near.size
    np.testing.assert_allclose(depth[near], depth_ref[near], atol=1e-4)
    far = m.vis.map.zfar * m.stat.extent * 0.99
    np.testing.assert_array_equal(depth > far, depth_ref > far)


def test_sim_config_rejects_an_unknown_depth_pass():
    from robot_io.sim.world import SimConfig

    with pytest.raises(ValueError, match="depth_pass"):
        SimConfig(depth_pass="both")
