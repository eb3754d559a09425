"""franky-sim's arm mended as the FR3 behaves (robot_io.sim.arm_mend, opt-in): the pose it
reports is the measured one, and it trails a straight move by about a millimetre, where
franky-sim 1.0.4 reports the commanded pose and trails by 0.1 s of the motion (4-13 mm)."""

from __future__ import annotations

import numpy as np
import pytest

from robot_io.sim.arm_mend import ArmMendConfig


def test_bad_mend_settings_are_refused_by_name():
    with pytest.raises(ValueError, match="velocity_filter_s must be >= 0"):
        ArmMendConfig(velocity_filter_s=-0.1)
    with pytest.raises(ValueError, match="jump_rad_s must be > 0"):
        ArmMendConfig(jump_rad_s=0.0)


@pytest.mark.sim
def test_the_mended_arm_reports_where_it_is_and_keeps_up_with_its_move():
    """In the physics process (SimConfig.process "own": the config travels as JSON), the
    reported pose lies within 0.5 mm of the physics' at every move's end, and moves at the
    plans' approach dynamics (0.5, 0.3) end within 2 mm of their target. Measured: 0.65-0.97
    mm, where franky-sim's own trail 4.3-4.7 mm and report the target; a transit move
    (dynamics 1) ends 0.6-5.8 mm short (its velocity filter's lag), franky-sim's 12-13 mm."""
    from dataclasses import replace

    from robot_io.franky_robot import FrankyRobot, RobotConfig
    from robot_io.sim.spec import ObjectSpec, SceneSpec
    from robot_io.sim.world import SimConfig, SimWorld

    spec = SceneSpec(name="mend", objects=(ObjectSpec("mug", "mug", xy_m=(0.6, 0.35)),))
    with SimWorld(spec, replace(SimConfig(), arm=ArmMendConfig())) as world:
        robot = FrankyRobot(RobotConfig(hostname=world.hostname))
        base_world = np.linalg.inv(world.T_world_base)
        target = robot.state().T_base_ee.copy()
        moves = ((0.5, (0.0, 0.0, -0.12)), (1.0, (0.10, 0.0, 0.10)), (0.3, (-0.05, 0.0, -0.05)))
        for dynamics, step_m in moves:
            target[:3, 3] += step_m
            robot.move(target, dynamics=dynamics)
            true = (base_world @ world.ee_pose())[:3, 3]
            reported = robot.state().T_base_ee[:3, 3]
            assert np.linalg.norm(reported - true) < 0.0005, (dynamics, reported, true)
            if dynamics < 1.0:
                assert np.linalg.norm(true - target[:3, 3]) < 0.002, (dynamics, true, target)
