"""Where the engine's frames and robot come from: the simulated FR3, a data set, RealSense.

A source owns the hardware (or its stand-in) for one session. The engine only uses the
members of :class:`Source`; nothing here holds Gaussians or selections.

- :class:`SimSource`: franky-sim's FR3 on the simulated tabletop, driven through franky on
  127.0.0.1 exactly as a real arm; scans move the wrist camera along the scan path; the
  fixed third-person cameras give live frames for tracking; ground-truth object poses judge
  executions.
- :class:`DatasetSource`: a recorded data set; no robot, no live frames.
- :class:`RealSource`: RealSense cameras by serial number (poses from a calibration file)
  and, optionally, a real FR3 by IP. Scanning reads the fixed cameras without moving the
  arm: a scan path on a real arm is motion, and every motion needs an approved plan.
- :class:`RobotOnlySource`: a real FR3 without cameras, to execute on a saved scene.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from robot_io.frame import Frame
from robot_io.progress import ProgressFn, no_progress

if TYPE_CHECKING:
    from robot_io.robot import Robot
    from robot_io.sim.spec import SceneSpec


@dataclass(frozen=True)
class TableInfo:
    """The support surface, for drawing and for the grasp sampler's table test."""

    center_xy_m: tuple[float, float] = (0.45, 0.0)  # [m]
    size_xy_m: tuple[float, float] = (1.4, 1.4)  # [m]
    height_m: float = 0.0  # table top z [m]
    color: tuple[float, float, float] = (0.62, 0.5, 0.38)  # RGB in [0, 1]

    @property
    def plane(self) -> np.ndarray:  # [4] a, b, c, d with the normal up
        return np.array([0.0, 0.0, 1.0, -self.height_m])


class MoveObject(Protocol):
    """Move a simulated object by the world motion ``T`` [4, 4] as a person would."""

    def __call__(self, name: str, T: np.ndarray, *, duration_s: float = 2.0) -> None: ...


class Source(Protocol):
    """What the engine needs from the world it works in.

    The optional capabilities are members too, ``None`` or empty where a source lacks
    them; the sources here subclass this protocol for those defaults.
    """

    kind: str  # "sim" | "dataset" | "realsense" | "robot"
    description: str  # one line for the operator
    T_world_base: np.ndarray  # [4, 4]
    robot: Robot | None = None  # the arm the engine may move (robot_io.franky_robot)
    table: TableInfo | None = None  # the support surface, when it is known
    spec: SceneSpec | None = None  # the simulated scene (a built scene stores it)
    object_names: tuple[str, ...] = ()  # the simulated objects (ground-truth names)
    move_object: MoveObject | None = None  # simulator only

    def scan(self, progress: ProgressFn = no_progress) -> list[Frame]: ...
    # One frame per tracking camera (or per camera named), now.
    def live_frames(self, cameras: Sequence[str] | None = None) -> list[Frame]: ...

    def read_q(self) -> np.ndarray | None:  # [7] (or with fingers) joints [rad, m]
        return None

    def object_pose(self, name: str) -> np.ndarray | None:  # ground truth, sim only
        return None

    def sleep(self, seconds: float) -> None:  # in the robot's clock
        time.sleep(seconds)

    def close(self) -> None:
        return None


def _tracking_cameras(offered: tuple[str, ...], asked: Sequence[str] | None) -> tuple[str, ...]:
    """The cameras ``live_frames`` reads: all ``offered`` ones, or the ``asked`` subset."""
    if asked is None:
        return offered
    unknown = [n for n in asked if n not in offered]
    if unknown:
        raise ValueError(f"live_frames: {unknown} are not tracking cameras ({offered})")
    return tuple(asked)


# ---------------------------------------------------------------------------- simulator
@dataclass(frozen=True)
class SimSourceConfig:
    """The simulated tabletop a :class:`SimSource` starts."""

    seed: int = 0  # random arrangement of this seed (when no spec is given)
    spec: str | None = None  # scene spec JSON path instead of a random arrangement
    scan_frames: int = 30  # wrist frames per scan
    # Extra views of each cabinet's front per scan (the scan arc looks down and barely sees
    # a drawer's handle; ScanConfig.front_views)
    front_views: int = 0
    # Fixed cameras the tracker may read; it keeps the one that sees the object best
    # (TrackConfig.max_cameras).
    track_cameras: tuple[str, ...] = ("left", "right")
    # The arm's contact reflex [N] (SimConfig.reflex_force_n); None: none, as in franky-sim.
    reflex_force_n: float | None = None


class SimSource(Source):
    """franky-sim's FR3 on the simulated tabletop (see ``robot_io.sim``)."""

    kind = "sim"

    def __init__(self, config: SimSourceConfig = SimSourceConfig()):
        from robot_io.franky_robot import FrankyRobot, RobotConfig
        from robot_io.sim.spec import load_spec, random_spec
        from robot_io.sim.world import SimConfig, SimWorld

        self.config = config
        self.spec = load_spec(config.spec) if config.spec else random_spec(config.seed)
        self.world = SimWorld(self.spec, SimConfig(reflex_force_n=config.reflex_force_n)).start()
        try:
            self.robot = FrankyRobot(RobotConfig(hostname=self.world.hostname))
            names = set(self.world.camera_names)
            missing = [c for c in config.track_cameras if c not in names]
            if missing:
                raise ValueError(
                    f"track_cameras {missing} are not cameras of the simulated world "
                    f"(it has {sorted(names)})"
                )
        except BaseException:
            self.world.stop()
            raise
        t = self.spec.table
        self.table = TableInfo(
            tuple(t.center_xy_m), tuple(t.size_xy_m), float(t.height_m), tuple(t.color)
        )
        self.T_world_base = self.world.T_world_base
        self.object_names = self.world.object_names
        self.description = (
            f"simulated FR3 (franky-sim on {self.world.hostname}), scene "
            f"{self.spec.name!r}: {', '.join(self.world.object_names)}"
        )
        self.home_poses = {n: self.world.object_pose(n) for n in self.world.object_names}

    def scan(self, progress: ProgressFn = no_progress) -> list[Frame]:
        from robot_io.scan import ScanConfig
        from robot_io.sim.capture import capture_scan

        config = replace(
            ScanConfig(), frames=self.config.scan_frames, front_views=self.config.front_views
        )
        return capture_scan(self.world, config, robot=self.robot, progress=progress)

    def live_frames(self, cameras: Sequence[str] | None = None) -> list[Frame]:
        from robot_io.sim.camera import SimCamera

        names = _tracking_cameras(self.config.track_cameras, cameras)
        # The tracker reads colour and depth only: no label pass (a second render).
        return [SimCamera(self.world, name, labels=False).read() for name in names]

    def read_q(self) -> np.ndarray | None:
        return self.world.joint_positions()

    def object_pose(self, name: str) -> np.ndarray | None:
        return self.world.object_pose(name) if name in self.world.object_names else None

    def sleep(self, seconds: float) -> None:
        self.world.wait_sim(seconds)

    def move_object(self, name: str, T: np.ndarray, *, duration_s: float = 2.0) -> None:
        """Move object ``name`` by the world motion ``T`` [4,4] as a person would, smoothly."""
        if name not in self.world.object_names:
            raise ValueError(
                f"no object {name!r} in the simulated scene; objects: {self.world.object_names}"
            )
        from robot_io.sim.motions import slerp_increments

        steps = max(1, round(duration_s * 30))  # 30 Hz, like a hand seen on video
        for inc in slerp_increments(T, steps):
            self.world.perturb(name, inc)
            self.world.wait_sim(duration_s / steps)

    def close(self) -> None:
        self.world.stop()


# ---------------------------------------------------------------------------- data set
class DatasetSource(Source):
    """A recorded data set: its frames are the scan; there is no robot and nothing live."""

    kind = "dataset"

    def __init__(self, path: str | Path, *, color: str | None = None):
        from robot_io.importers import load_any

        self.path = Path(path)
        kwargs = {"color": color} if color else {}
        self.frames = list(load_any(self.path, **kwargs).frames)
        self.T_world_base = np.eye(4)
        self.description = f"data set {self.path} ({len(self.frames)} frames)"

    def scan(self, progress: ProgressFn = no_progress) -> list[Frame]:
        progress("scan", len(self.frames), len(self.frames))
        return list(self.frames)

    def live_frames(self, cameras: Sequence[str] | None = None) -> list[Frame]:
        raise RuntimeError(f"{self.description} is recorded: there are no live cameras to track")


# ---------------------------------------------------------------------------- real
@dataclass(frozen=True)
class RealSourceConfig:
    """RealSense cameras (poses from the calibration file) and an optional FR3."""

    calibration: str = ""  # calibration file (``graspsplats calibrate``): each camera's pose
    # Cameras as ``NAME=SERIAL`` (NAME as in the calibration file); () = every fixed camera of
    # the calibration, matched to the connected devices in serial-number order.
    cameras: tuple[str, ...] = ()
    robot_ip: str | None = None  # the FR3's address; None = no robot
    track_cameras: tuple[str, ...] = ()  # cameras the tracker reads; () = all
    frames_per_camera: int = 1  # frames each camera contributes to a scan


class RealSource(Source):
    """Real cameras and arm. Without hardware only its refusals are tested."""

    kind = "realsense"

    def __init__(self, config: RealSourceConfig):
        from robot_io.calibration import load_calibration
        from robot_io.realsense import RealSenseCamera, list_serials

        if not config.calibration:
            raise ValueError(
                "--source realsense needs --calibration FILE (from graspsplats calibrate): "
                "camera poses are never guessed"
            )
        self.config = config
        calib = load_calibration(config.calibration)
        pairs = _camera_serials(config.cameras, sorted(calib.T_world_cam), list_serials)
        self.cameras: dict[str, Any] = {}
        try:
            for name, serial in pairs:
                if name not in calib.T_world_cam:
                    raise ValueError(
                        f"camera {name!r}: the calibration file {config.calibration} has no pose"
                        f" for it (cameras: {sorted(calib.T_world_cam)}); calibrate it first"
                    )
                cam = RealSenseCamera(name, serial, T_world_cam=calib.T_world_cam[name])
                cam.start()
                self.cameras[name] = cam
            self.robot = None
            if config.robot_ip:
                from robot_io.franky_robot import FrankyRobot, RobotConfig

                self.robot = FrankyRobot(RobotConfig(hostname=config.robot_ip))
        except BaseException:
            self.close()
            raise
        self.T_world_base = np.asarray(calib.T_world_base, dtype=np.float64)
        self.description = f"RealSense {', '.join(self.cameras)}" + (
            f", FR3 at {config.robot_ip}" if self.robot is not None else ", no robot"
        )

    def scan(self, progress: ProgressFn = no_progress) -> list[Frame]:
        frames: list[Frame] = []
        total = len(self.cameras) * self.config.frames_per_camera
        for cam in self.cameras.values():
            for _ in range(self.config.frames_per_camera):
                frames.append(cam.read())
                progress("scan", len(frames), total)
        return frames

    def live_frames(self, cameras: Sequence[str] | None = None) -> list[Frame]:
        names = _tracking_cameras(self.config.track_cameras or tuple(self.cameras), cameras)
        return [self.cameras[n].read() for n in names]

    def read_q(self) -> np.ndarray | None:
        return None if self.robot is None else self.robot.state().q

    def close(self) -> None:
        for cam in getattr(self, "cameras", {}).values():
            cam.stop()


class RobotOnlySource(Source):
    """A real FR3 without cameras, posed by a calibration: ``graspsplats execute`` on a
    scene built earlier moves the arm through it; it has nothing to scan or track."""

    kind = "robot"

    def __init__(self, ip: str, calibration: str | None):
        from robot_io.calibration import load_calibration
        from robot_io.franky_robot import FrankyRobot, RobotConfig

        if not calibration:
            raise ValueError(
                f"--robot {ip}: needs --calibration FILE (world->base is never guessed)"
            )
        self.T_world_base = np.asarray(load_calibration(calibration).T_world_base, np.float64)
        self.robot = FrankyRobot(RobotConfig(hostname=ip))
        self.description = f"FR3 at {ip}"

    def scan(self, progress: ProgressFn = no_progress) -> list[Frame]:
        raise RuntimeError("a robot without cameras cannot scan; pass a built scene")

    def live_frames(self, cameras: Sequence[str] | None = None) -> list[Frame]:
        raise RuntimeError("a robot without cameras has nothing live")

    def read_q(self) -> np.ndarray | None:
        return self.robot.state().q


def _camera_serials(
    cameras: Sequence[str], calibrated: Sequence[str], list_serials: Callable[[], list[str]]
) -> list[tuple[str, str | None]]:
    """``(name, serial)`` pairs from ``NAME=SERIAL`` texts, or the calibrated names in order."""
    if cameras:
        out = []
        for text in cameras:
            name, sep, serial = text.partition("=")
            if not name or (sep and not serial):
                raise ValueError(f"camera {text!r}: expected NAME=SERIAL or NAME")
            out.append((name, serial or None))
        return out
    serials = list_serials()
    if not calibrated:
        raise ValueError("the calibration file has no fixed camera poses")
    if len(serials) < len(calibrated):
        raise RuntimeError(
            f"{len(calibrated)} calibrated cameras ({', '.join(calibrated)}) but "
            f"{len(serials)} RealSense devices connected; name them with NAME=SERIAL"
        )
    return list(zip(calibrated, sorted(serials), strict=False))


def parse_source(text: str, **options: Any) -> Source:
    """``sim`` | ``sim:SEED`` | ``sim:SPEC.json`` | a data-set path | ``realsense``."""
    if text == "sim" or text.startswith("sim:"):
        rest = text[4:]
        cfg = SimSourceConfig(**{k: v for k, v in options.items() if k in _SIM_FIELDS})
        if rest.isdigit():
            cfg = replace(cfg, seed=int(rest))
        elif rest:
            cfg = replace(cfg, spec=rest)
        return SimSource(cfg)
    if text == "realsense":
        return RealSource(RealSourceConfig(**{k: v for k, v in options.items() if k in _RS}))
    path = Path(text)
    if not path.exists():
        raise FileNotFoundError(
            f"--source {text}: neither 'sim', 'sim:SEED', 'realsense' nor an existing data set"
        )
    return DatasetSource(path)


_SIM_FIELDS = {"seed", "spec", "scan_frames", "front_views", "track_cameras"}
_RS = {"calibration", "cameras", "robot_ip", "track_cameras", "frames_per_camera"}
