"""GraspSplats robot_io layer: frames, cameras, robots, data sets, calibration, simulated world.

Knows nothing of Gaussians. Heavy optional dependencies (mujoco, franky, pyrealsense2) are
imported lazily inside the backend that needs them, and the public names below on first use,
so that importing one light module (``robot_io.progress``, ``robot_io.files``) does not
import cv2 and the data-set readers.
"""

from robot_io.exports import lazy_exports

_EXPORTS = {
    "Camera": "robot_io.camera",
    "ReplayCamera": "robot_io.camera",
    "Dataset": "robot_io.dataset",
    "load_dataset": "robot_io.dataset",
    "save_dataset": "robot_io.dataset",
    "Frame": "robot_io.frame",
    "Labels": "robot_io.frame",
    "import_7scenes": "robot_io.importers",
    "import_rgbd_frame": "robot_io.importers",
    "load_any": "robot_io.importers",
    "ProgressFn": "robot_io.progress",
    "no_progress": "robot_io.progress",
    "Robot": "robot_io.robot",
    "RobotState": "robot_io.robot",
    "DatasetError": "robot_io.validate",
    "DatasetExistsError": "robot_io.validate",
}

__all__ = sorted(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
