"""GraspSplats grasp layer: antipodal parallel-jaw grasps directly on Gaussians.

Grasp frame convention (see ``grasp.gripper``): z = approach (palm -> fingertips), y = closing
axis, origin = TCP between the pads; for the Franka Hand ``T_flange_grasp`` is
``Trans(0, 0, 0.1034) · Rz(-π/4)`` and ``T_grasp_ee = I`` for franky's TCP.

The public names are imported on first use: ``from grasp import GraspConfig`` (a command's
parser) must not import the sampler's numba kernels and scipy.
"""

from robot_io.exports import lazy_exports

_EXPORTS = {
    "SCENE_GRASP_CONFIG": "grasp.config",
    "GraspConfig": "grasp.config",
    "SurfaceConfig": "grasp.config",
    "FRANKA_HAND": "grasp.gripper",
    "UMI_GRIPPER": "grasp.gripper",
    "GripperConfig": "grasp.gripper",
    "T_flange_grasp": "grasp.gripper",
    "gripper_boxes": "grasp.gripper",
    "propose_grasps": "grasp.sampler",
    "propose_on_scene": "grasp.scene_grasps",
    "Grasp": "grasp.types",
    "GraspResult": "grasp.types",
}

__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
