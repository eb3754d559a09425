"""franky-sim's arm, mended where it behaves unlike the FR3 it stands in for.

franky-sim 1.0.4 differs from the hardware in two ways that matter to what the tasks
measure; :func:`mend_arm` patches both on the simulator's robot object:

- **The reported pose.** ``BaseRobot.kinematics`` returns pinocchio's ``data.oMf[tcp]`` by
  reference, and the inverse kinematics of each Cartesian command then overwrites it, so
  ``O_T_EE`` reads the commanded pose instead of the measured one (pressed on a cabinet top,
  reported z 0.130 m, true 0.168 m). The real FR3 reports the pose of its measured joints.
- **The arm's tracking.** Its joint PD is ``kp·(q_d − q) − kv·dq``: the damping opposes the
  motion itself, so a moving arm trails its target by about ``kv/kp · v`` (0.1 s × speed,
  up to 12 mm at a motion's end). The FR3's joint controller tracks its command within about
  a millimetre; damping the tracking error's velocity, ``kv·(dq_d − dq)``, with ``dq_d`` the
  command's own rate of change, does the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class ArmMendConfig:
    """Which of franky-sim's differences from the FR3 are mended (``SimConfig.arm``)."""

    measured_pose: bool = True  # O_T_EE from the measured joints, as the FR3 reports it
    velocity_feedforward: bool = True  # the joint PD damps the tracking error's velocity
    # The command's velocity is its finite difference, low-passed with this time constant:
    # franky-sim re-solves each step's inverse kinematics from the measured joints, so the
    # command jitters from step to step, and the damping should not amplify that [s]
    velocity_filter_s: float = 0.01
    # A command step faster than this is a jump (a new motion's first step, a hold at the
    # measured joints after a lost link), not a trajectory (the FR3's joints reach 2.6
    # rad/s at most): it adds no velocity [rad/s]
    jump_rad_s: float = 3.0

    def __post_init__(self) -> None:
        if not self.velocity_filter_s >= 0:
            raise ValueError(
                f"ArmMendConfig.velocity_filter_s must be >= 0, got {self.velocity_filter_s}"
            )
        if not self.jump_rad_s > 0:
            raise ValueError(f"ArmMendConfig.jump_rad_s must be > 0, got {self.jump_rad_s}")


def mend_arm(robot: Any, timestep_s: float, config: ArmMendConfig = ArmMendConfig()) -> None:
    """Patch franky-sim's ``robot`` (a ``BaseRobot``) in place; ``timestep_s``: the physics
    step, at which the joint command is re-applied."""
    if config.measured_pose:
        kinematics = robot.kinematics
        robot.kinematics = lambda q: kinematics(q).copy()  # an SE3 of its own
    if config.velocity_feedforward:
        _track_with_feedforward(robot, timestep_s, config)


def _track_with_feedforward(robot: Any, dt: float, config: ArmMendConfig) -> None:
    import pinocchio as pin

    names = ("_BaseRobot__model", "_BaseRobot__data")
    if not all(hasattr(robot, n) for n in names) or not hasattr(robot, "_joint_position_control"):
        raise RuntimeError(
            "ArmMendConfig.velocity_feedforward: this franky-sim's robot has no joint PD to "
            "mend (BaseRobot._joint_position_control); set velocity_feedforward=False"
        )
    alpha = 1.0 if config.velocity_filter_s <= 0 else min(1.0, dt / config.velocity_filter_s)
    last: dict[str, np.ndarray | None] = {"q_d": None, "dq_d": None}

    def control(target_q: np.ndarray) -> None:
        st = robot._get_state()
        q, dq = np.array(st.q), np.array(st.dq)
        model, data = robot._BaseRobot__model, robot._BaseRobot__data  # set_load renews data
        pin.computeAllTerms(model, data, q, dq)
        coriolis = data.nle - data.g
        target_q = np.asarray(target_q, dtype=np.float64)
        prev, dq_d = last["q_d"], last["dq_d"]
        if dq_d is None:
            dq_d = np.zeros_like(q)
        raw = np.zeros_like(q) if prev is None else (target_q - prev) / dt
        if np.max(np.abs(raw)) > config.jump_rad_s:
            raw = np.zeros_like(q)  # a jump: no velocity of its own
        dq_d = dq_d + alpha * (raw - dq_d)
        last["q_d"], last["dq_d"] = target_q.copy(), dq_d
        tau = robot.kp * (target_q - q) + robot.kv * (dq_d - dq) + coriolis
        robot.torque_control(tau)

    robot._joint_position_control = control
