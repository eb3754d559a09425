"""The ``Robot`` protocol and the state it reports."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class RobotState:
    q: np.ndarray  # [7] joint angles [rad]
    T_base_ee: np.ndarray  # [4, 4] end-effector (between the fingertips) in the base frame
    gripper_width_m: float  # current opening [m]


@runtime_checkable
class Robot(Protocol):
    def state(self) -> RobotState: ...

    def move(self, T_base_ee: np.ndarray) -> None: ...

    def move_joints(self, q: np.ndarray) -> None: ...

    def grasp(self, width_m: float, force_n: float) -> bool: ...

    def open(self) -> None: ...

    def stop(self) -> None: ...
