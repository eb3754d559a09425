"""GraspSplats robot_io layer: frames, cameras, robots, data sets, calibration, simulated world.

Knows nothing of Gaussians. Heavy optional dependencies (mujoco, franky, pyrealsense2) are
imported lazily inside the backend that needs them.
"""

from robot_io.frame import Frame, Labels
from robot_io.progress import ProgressFn, no_progress

__all__ = ["Frame", "Labels", "ProgressFn", "no_progress"]
