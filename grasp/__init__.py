"""GraspSplats grasp layer: antipodal parallel-jaw grasps directly on Gaussians.

Grasp frame convention (see ``grasp.gripper``): z = approach (palm -> fingertips), y = closing
axis, origin = TCP between the pads; for the Franka Hand ``T_flange_grasp`` is
``Trans(0, 0, 0.1034) · Rz(-π/4)`` and ``T_grasp_ee = I`` for franky's TCP.
"""

from grasp.config import SCENE_GRASP_CONFIG, GraspConfig, SurfaceConfig
from grasp.gripper import FRANKA_HAND, UMI_GRIPPER, GripperConfig, T_flange_grasp, gripper_boxes
from grasp.sampler import propose_grasps
from grasp.scene_grasps import propose_on_scene
from grasp.types import Grasp, GraspResult

__all__ = [
    "FRANKA_HAND",
    "SCENE_GRASP_CONFIG",
    "UMI_GRIPPER",
    "Grasp",
    "GraspConfig",
    "GraspResult",
    "GripperConfig",
    "SurfaceConfig",
    "T_flange_grasp",
    "gripper_boxes",
    "propose_grasps",
    "propose_on_scene",
]
