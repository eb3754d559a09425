"""GraspSplats robot_io layer: frames, cameras, robots, data sets, calibration, simulated world.

Knows nothing of Gaussians. Heavy optional dependencies (mujoco, franky, pyrealsense2) are
imported lazily inside the backend that needs them.
"""

from robot_io.camera import Camera, ReplayCamera
from robot_io.dataset import Dataset, load_dataset, save_dataset
from robot_io.frame import Frame, Labels
from robot_io.importers import import_7scenes, import_rgbd_frame, load_any
from robot_io.progress import ProgressFn, no_progress
from robot_io.robot import Robot, RobotState
from robot_io.validate import DatasetError, DatasetExistsError

__all__ = [
    "Camera",
    "Dataset",
    "DatasetError",
    "DatasetExistsError",
    "Frame",
    "Labels",
    "ProgressFn",
    "ReplayCamera",
    "Robot",
    "RobotState",
    "import_7scenes",
    "import_rgbd_frame",
    "load_any",
    "load_dataset",
    "no_progress",
    "save_dataset",
]
