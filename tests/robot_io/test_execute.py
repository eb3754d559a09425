"""Executing approved plans on franky-sim: refusals, connection loss, stop, reflex, retries.

Grasps proposed on a scan and then executed are the app's (tests/app/test_execute_grasps.py).
"""

from __future__ import annotations

import contextlib
import threading

import numpy as np
import pytest

from robot_io.approval import ApprovalError
from robot_io.plans import PlanConfig, grasp_plan
from robot_io.reach import PlanRefusedError
from robot_io.sim.spec import ObjectSpec, SceneSpec
from tests.robot_io.sim_helpers import cable_pulled_while_descending, executor_on

SPEC = SceneSpec(
    name="execute-test",
    objects=(
        ObjectSpec("mug", "mug", xy_m=(0.5, 0.12), yaw_deg=-90.0),
        ObjectSpec("screwdriver", "screwdriver", xy_m=(0.5, -0.15), yaw_deg=0.0),
    ),
)


@pytest.fixture(scope="module")
def sim():
    with executor_on(SPEC) as sim:
        yield sim


def _plan_above(world, dx=0.0, z=0.25):
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (0.45 + dx, 0.0, z)
    cfg = PlanConfig(hold_s=0.2, settle_s=0.05)
    return grasp_plan(T, 0.03, world.T_world_base, cfg, target="mug")


@pytest.mark.sim
def test_refusals_come_before_any_motion(sim):
    world, _, gate, ex, _ = sim
    # The arm may still be settling onto the last test's home pose (15 mrad off it on a
    # clean-clone CI run, drifting 2 mrad while the refusals ran): let it come to rest first.
    world.wait_sim(1.0)
    q0 = world.joint_positions()
    plan = _plan_above(world)
    with pytest.raises(ApprovalError, match="not approved"):
        ex.execute(plan, None)
    token = gate.issue(plan).token
    gate.scene_changed()
    with pytest.raises(ApprovalError, match="stale"):
        ex.execute(plan, token)
    far = _plan_above(world, dx=0.5)
    with pytest.raises(PlanRefusedError, match="outside the workspace box"):
        ex.execute(far, gate.issue(far).token)
    high = _plan_above(world, dx=0.3, z=0.65)
    with pytest.raises(PlanRefusedError, match="out of reach"):
        ex.execute(high, gate.issue(high).token)
    np.testing.assert_allclose(world.joint_positions(), q0, atol=2e-3)  # nothing moved


@pytest.mark.sim
def test_connection_loss_mid_motion_is_reported_and_recovered(sim):
    world, robot, gate, ex, q_home = sim
    plan = _plan_above(world, z=0.12)
    with cable_pulled_while_descending(world):  # silent for 1.5 s on the way down
        res = ex.execute(plan, gate.issue(plan).token)
    assert not res.ok and res.error_kind == "connection" and res.recovered, res
    assert "lost the connection" in res.reason
    # Same program, same objects: the arm takes commands again.
    robot.move_joints(q_home)
    world.wait_sim(0.5)  # the simulated arm trails franky's trajectory by a few hundredths
    np.testing.assert_allclose(world.joint_positions()[:7], q_home, atol=0.01)


@pytest.mark.sim
def test_stop_works_mid_motion(sim):
    world, robot, gate, ex, q_home = sim
    plan = _plan_above(world, z=0.1)
    z_start = world.ee_pose()[2, 3]
    threading.Timer(1.0, ex.abort).start()
    res = ex.execute(plan, gate.issue(plan).token)
    assert not res.ok and res.error_kind == "stopped" and res.recovered, res
    z_stop = world.ee_pose()[2, 3]
    assert 0.12 < z_stop < z_start  # stopped on the way down
    robot.move_joints(q_home)


@pytest.mark.sim
def test_a_hand_stopped_short_of_its_grasp_does_not_close_and_backs_off():
    spec = SceneSpec(name="blocked", objects=(ObjectSpec("cabinet", "cabinet", xy_m=(0.45, 0.36)),))
    with executor_on(spec) as (world, robot, gate, ex, _):
        # A grasp 1 cm inside the fixed cabinet's top: the fingertips land on the top, 1 cm
        # short and more (the hand tilts on it), past the 6 mm a close allows.
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = (0.45, 0.36, world.object_boxes("cabinet")[..., 2].max() - 0.01)
        plan = grasp_plan(T, 0.03, world.T_world_base, PlanConfig(hold_s=0.2), target="cabinet")
        res = ex.execute(plan, gate.issue(plan).token)
        assert not res.ok and res.error_kind == "blocked" and res.failed_step == "close", res
        assert "something is in the way" in res.reason and res.gripper_width_m is None, res
        # The open hand went back up its approach to the pre-grasp, off the cabinet.
        pre = next(s for s in plan.steps if s.label == "pre-grasp").T_base_ee
        world.wait_sim(0.5)  # franky-sim's arm trails a motion's end, then settles
        T_world_pre = world.T_world_base @ pre
        assert np.linalg.norm(world.ee_pose()[:3, 3] - T_world_pre[:3, 3]) < 0.003, res.log
        assert robot.state().gripper_width_m > 0.07 and not world.finger_contacts(), res.log
        # (Free approaches pass the same check in every executed grasp: tests/app/.)


def test_a_reflex_is_reported_and_cleared():
    import franky

    from robot_io.franky_robot import MotionError

    class Arm:  # franky-sim does not simulate reflexes; the real arm raises like this
        recovered = 0

        def move(self, motion, asynchronous=False):
            raise franky.ControlException(
                'libfranka: Move command aborted: motion aborted by reflex! ["cartesian_reflex"]'
            )

        def recover_from_errors(self):
            self.recovered += 1

    robot = _robot_on(Arm())
    with pytest.raises(MotionError, match="reflex") as e:
        robot.move(np.diag([1.0, -1.0, -1.0, 1.0]))
    assert e.value.kind == "reflex" and e.value.recovered and robot._robot.recovered == 1


@pytest.mark.sim
def test_a_motion_cut_short_by_the_planner_is_finished_from_where_the_arm_stopped(sim):
    world, robot, _, _, q_home = sim
    real = robot._robot

    class Failing:  # the first motion runs part of the way, then fails as Ruckig's -111 did
        motions = 0

        def __getattr__(self, name):
            return getattr(real, name)

        def move(self, motion, asynchronous=False):
            self.motions += 1
            if self.motions > 1:
                return real.move(motion, asynchronous=asynchronous)
            real.move(motion, asynchronous=True)
            world.wait_sim(0.5)
            real.stop()
            with contextlib.suppress(Exception):  # "Move command preempted"
                real.join_motion()
            self.stopped_at = robot.state().T_base_ee[:3, 3]
            raise RuntimeError("Motion planner failed with error code -111")

    T_start = robot.state().T_base_ee
    T = T_start.copy()
    T[:3, 3] += (0.0, 0.12, -0.08)
    robot._robot = Failing()
    try:
        robot.move(T)
        assert robot._robot.motions == 2
        stopped_at = robot._robot.stopped_at
    finally:
        robot._robot = real
    # It did stop part of the way, and the fresh motion went on from there to the target.
    assert (
        0.01
        < np.linalg.norm(stopped_at - T_start[:3, 3])
        < np.linalg.norm(T[:3, 3] - T_start[:3, 3]) - 0.01
    )
    assert np.linalg.norm(robot.state().T_base_ee[:3, 3] - T[:3, 3]) < 0.002
    robot.move_joints(q_home)


class _PlannerArm:
    """Raises franky's planner error (a Ruckig failure, as CI met mid-scan) ``fails`` times."""

    def __init__(self, fails: int):
        self.fails, self.motions, self.recovered = fails, [], 0

    def move(self, motion, asynchronous=False):
        if any(m is motion for m in self.motions):  # franky refuses to run a motion twice
            raise AssertionError("the same motion object was run again")
        self.motions.append(motion)
        if len(self.motions) <= self.fails:
            raise RuntimeError("Motion planner failed with error code -111")

    def recover_from_errors(self):
        self.recovered += 1


def _robot_on(arm, **config):
    import franky

    from robot_io.franky_robot import FrankyRobot, RobotConfig

    robot = FrankyRobot.__new__(FrankyRobot)
    robot.config, robot._franky, robot._robot = RobotConfig(**config), franky, arm
    robot._stop_requested = threading.Event()
    return robot


def test_a_planner_failure_is_retried_with_a_fresh_motion_to_the_same_target():
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[:3, 3] = (0.4, 0.1, 0.3)
    arm = _PlannerArm(fails=2)
    _robot_on(arm).move(T)  # two failures, then the third try runs
    assert len(arm.motions) == 3 and arm.recovered == 2
    targets = [np.asarray(m.target.pose.end_effector_pose.matrix) for m in arm.motions]
    for target in targets:
        np.testing.assert_allclose(target, T, atol=1e-12)

    arm = _PlannerArm(fails=1)
    _robot_on(arm).move_joints(np.zeros(7))
    assert len(arm.motions) == 2 and arm.recovered == 1


def test_a_planner_failure_on_every_try_is_reported_as_such():
    from robot_io.franky_robot import MotionError

    arm = _PlannerArm(fails=99)
    with pytest.raises(MotionError, match=r"error code -111 on all 3 tries; errors cleared$") as e:
        _robot_on(arm).move(np.diag([1.0, -1.0, -1.0, 1.0]))
    assert e.value.kind == "planner" and e.value.recovered and len(arm.motions) == 3

    arm = _PlannerArm(fails=99)
    with pytest.raises(MotionError, match=r"error code -111; errors cleared$") as e:
        _robot_on(arm, planner_retries=0).move_joints(np.zeros(7))
    assert e.value.kind == "planner" and len(arm.motions) == 1

    # A stop() asked for while the errors were being cleared ends the motion: no retry.
    class StopDuringRecovery(_PlannerArm):
        def recover_from_errors(self):
            super().recover_from_errors()
            robot._stop_requested.set()

    arm = StopDuringRecovery(fails=1)
    robot = _robot_on(arm)
    with pytest.raises(MotionError, match="stopped on request") as e:
        robot.move(np.diag([1.0, -1.0, -1.0, 1.0]))
    assert e.value.kind == "stopped" and len(arm.motions) == 1
    assert not robot._stop_requested.is_set()

    # A reflex is the arm refusing the motion: it is never re-issued.
    class Reflex(_PlannerArm):
        def move(self, motion, asynchronous=False):
            self.motions.append(motion)
            raise RuntimeError("libfranka: Move command aborted: motion aborted by reflex!")

    arm = Reflex(0)
    with pytest.raises(MotionError) as e:
        _robot_on(arm).move(np.diag([1.0, -1.0, -1.0, 1.0]))
    assert e.value.kind == "reflex" and len(arm.motions) == 1

    from robot_io.franky_robot import FrankyRobot, RobotConfig

    with pytest.raises(ValueError, match="planner_retries"):
        FrankyRobot(RobotConfig(planner_retries=-1))


def test_a_failed_gripper_command_is_a_reported_step_failure():
    import franky

    from robot_io.franky_robot import FrankyRobot, MotionError, RobotConfig

    class Hand:  # franky-sim's gripper answers "Command failed!" like this
        def grasp(self, *a, **k):
            raise franky.CommandException("libfranka gripper: Command failed!")

        def move(self, *a, **k):
            raise franky.CommandException("libfranka gripper: Command failed!")

    robot = FrankyRobot.__new__(FrankyRobot)
    robot.config, robot._franky, robot._gripper = RobotConfig(), franky, Hand()
    robot._robot = object()  # linked: only the hand is under test
    for call in (lambda: robot.grasp(0.02, 40.0), lambda: robot.open(0.08)):
        with pytest.raises(MotionError, match=r"gripper .* failed") as e:
            call()
        assert e.value.kind == "gripper" and e.value.recovered


def test_a_net_exception_of_libfrankas_sockets_is_a_lost_link_that_a_reconnect_mends():
    """Poco's "Net Exception" reaches Python as a bare RuntimeError (a soak met it in a state
    read, and every read after it failed the same way): it is a connection loss."""
    from types import SimpleNamespace

    import franky

    from robot_io.franky_robot import FrankyRobot, MotionError, RobotConfig

    class Dead:
        @property
        def current_cartesian_state(self):
            raise RuntimeError("Net Exception")

    pose = SimpleNamespace(end_effector_pose=SimpleNamespace(matrix=np.eye(4)))
    live = SimpleNamespace(
        current_cartesian_state=SimpleNamespace(pose=pose),
        current_joint_state=SimpleNamespace(position=np.zeros(7)),
    )
    robot = FrankyRobot.__new__(FrankyRobot)
    robot.config, robot._franky = RobotConfig(reconnect_timeout_s=0.0), franky
    robot._robot, robot._gripper = Dead(), SimpleNamespace(width=0.05)
    robot._link_lock, robot._stop_requested = threading.Lock(), threading.Event()
    links: list[int] = []

    def connect() -> None:
        links.append(1)
        robot._robot, robot._gripper = live, SimpleNamespace(width=0.04)

    robot._connect = connect
    with pytest.raises(MotionError, match=r"lost the connection .*Net Exception.*reconnected") as e:
        robot.state()
    assert e.value.kind == "connection" and e.value.recovered and links == [1]
    assert robot.state().gripper_width_m == 0.04  # the new link reads
    # Any other error is no lost link: it is raised as it is, nothing reconnects.
    robot._gripper = SimpleNamespace()
    with pytest.raises(AttributeError):
        robot.state()
    assert links == [1]
