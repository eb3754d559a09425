"""Camera calibration from a ChArUco board: fixed cameras, the wrist camera, the robot base.

- Fixed cameras: ``solvePnP`` on the board's corners gives ``T_cam_board``; with the board's
  pose in the world, ``T_world_cam = T_world_board @ inv(T_cam_board)``.
- Wrist camera (eye-in-hand): board observations at several arm poses, each with the arm's
  ``T_base_ee``, go to OpenCV's ``calibrateHandEye`` for ``T_ee_cam``.
- The results go to a calibration JSON file (written atomically) that the engine loads;
  calibration is never pasted into code.

Board frame (OpenCV's ChArUco convention): origin at the board's top-left corner as drawn,
x along the image columns, y along the rows, z into the board.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_io.files import write_file_atomic
from robot_io.geometry import is_rigid, nearest_rotation

CALIBRATION_VERSION = 1


class CalibrationError(ValueError):
    """A calibration that cannot be computed or read; the message says what to fix."""


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board; defaults fit on A4 paper at 40 mm squares."""

    squares_x: int = 7  # squares along the board's x (image columns)
    squares_y: int = 5  # squares along y (rows)
    square_m: float = 0.04  # chessboard square side [m]
    marker_m: float = 0.03  # ArUco marker side inside the white squares [m]
    dictionary: str = "DICT_4X4_50"  # cv2.aruco predefined dictionary
    min_corners: int = 8  # fewer detected corners than this: no pose
    margin_m: float = 0.02  # white border round the squares: markers need a quiet zone [m]

    @property
    def size_m(self) -> tuple[float, float]:
        """Printed extent, border included [m]."""
        m = 2 * self.margin_m
        return (self.squares_x * self.square_m + m, self.squares_y * self.square_m + m)

    def cv_board(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, d
        )

    def image(self, px_per_square: int = 120) -> np.ndarray:
        """The board with its border [H, W] uint8 (print it, or texture a simulated one)."""
        margin = round(self.margin_m / self.square_m * px_per_square)
        w = self.squares_x * px_per_square + 2 * margin
        h = self.squares_y * px_per_square + 2 * margin
        return self.cv_board().generateImage((w, h), marginSize=margin, borderBits=1)


def _as_gray(image: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(image)
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    return img


def detect_corners(image: np.ndarray, board: CharucoBoard) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners seen in ``image`` (RGB or gray): board points [N, 3] and pixels [N, 2].

    Returns empty arrays when the board is not seen.
    """
    import cv2

    cb = board.cv_board()
    detector = cv2.aruco.CharucoDetector(cb)
    corners, ids, _, _ = detector.detectBoard(_as_gray(image))
    if ids is None or len(ids) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    obj = cb.getChessboardCorners()[ids.reshape(-1)]
    return np.asarray(obj, np.float64), np.asarray(corners, np.float64).reshape(-1, 2)


def board_pose(
    image: np.ndarray,
    K: np.ndarray,  # [3, 3]
    board: CharucoBoard,
    dist: np.ndarray | None = None,  # distortion coefficients (None = none)
) -> tuple[np.ndarray, float] | None:
    """``(T_cam_board [4, 4], RMS reprojection error [px])``, or None when too few corners."""
    import cv2

    obj, img = detect_corners(image, board)
    if len(obj) < board.min_corners:
        return None
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64)
    K = np.asarray(K, np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - img) ** 2, axis=1))))
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.reshape(3)
    return T, rms


def fixed_camera_pose(
    image: np.ndarray, K: np.ndarray, board: CharucoBoard, T_world_board: np.ndarray
) -> tuple[np.ndarray, float]:
    """``(T_world_cam, RMS [px])`` of a fixed camera that sees the board at ``T_world_board``."""
    found = board_pose(image, K, board)
    if found is None:
        raise CalibrationError(
            f"the board ({board.squares_x}x{board.squares_y} {board.dictionary}) is not seen "
            f"well enough (fewer than {board.min_corners} corners): move the board into view"
        )
    T_cam_board, rms = found
    return np.asarray(T_world_board) @ np.linalg.inv(T_cam_board), rms


def hand_eye(
    T_base_ee: Sequence[np.ndarray],  # [P] arm poses [4, 4]
    T_cam_board: Sequence[np.ndarray],  # [P] board seen from the wrist camera at those poses
    method: str = "PARK",  # cv2.CALIB_HAND_EYE_<method>: TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS
) -> np.ndarray:
    """``T_ee_cam`` [4, 4]: the wrist camera in the EE frame (eye-in-hand, ``calibrateHandEye``)."""
    import cv2

    if len(T_base_ee) != len(T_cam_board):
        raise CalibrationError(
            f"{len(T_base_ee)} arm poses but {len(T_cam_board)} board observations"
        )
    if len(T_base_ee) < 3:
        raise CalibrationError(
            f"hand-eye calibration needs at least 3 poses (better 8+), got {len(T_base_ee)}"
        )
    A = [np.asarray(T) for T in T_base_ee]
    B = [np.asarray(T) for T in T_cam_board]
    R, t = cv2.calibrateHandEye(
        [T[:3, :3] for T in A],
        [T[:3, 3] for T in A],
        [T[:3, :3] for T in B],
        [T[:3, 3] for T in B],
        method=getattr(cv2, f"CALIB_HAND_EYE_{method}"),
    )
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t).reshape(3)
    return T


def base_to_board(
    T_base_ee: Sequence[np.ndarray], T_cam_board: Sequence[np.ndarray], T_ee_cam: np.ndarray
) -> np.ndarray:
    """``T_base_board`` [4, 4] averaged over the observations (rotation by SVD projection)."""
    Ts = [np.asarray(a) @ T_ee_cam @ np.asarray(b) for a, b in zip(T_base_ee, T_cam_board)]
    T = np.eye(4)
    T[:3, :3] = nearest_rotation(sum(T[:3, :3] for T in Ts))
    T[:3, 3] = np.mean([T[:3, 3] for T in Ts], axis=0)
    return T


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """``(translation error [m], rotation error [deg])`` between two poses."""
    dR = np.asarray(T_est)[:3, :3].T @ np.asarray(T_true)[:3, :3]
    ang = math.degrees(math.acos(float(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
    return float(np.linalg.norm(np.asarray(T_est)[:3, 3] - np.asarray(T_true)[:3, 3])), ang


# ---------------------------------------------------------------------------- the file
@dataclass(frozen=True)
class Calibration:
    """Everything that ties cameras and robot together; the engine loads it from a file."""

    T_world_base: np.ndarray  # [4, 4] robot base in the world
    T_world_cam: dict[str, np.ndarray] = field(default_factory=dict)  # fixed cameras [4, 4]
    T_ee_cam: dict[str, np.ndarray] = field(default_factory=dict)  # hand-mounted cameras [4, 4]
    K: dict[str, np.ndarray] = field(default_factory=dict)  # intrinsics per camera [3, 3]
    residual_px: dict[str, float] = field(default_factory=dict)  # RMS reprojection per camera
    source: str = ""  # how it was made ("franky-sim ChArUco 7x5", ...)
    created_s: float = 0.0  # time.time() of the calibration [s]

    def to_json(self) -> dict:
        def m(T):
            return np.round(np.asarray(T, np.float64), 9).tolist()

        return {
            "version": CALIBRATION_VERSION,
            "units": "m",
            "frames": "T_a_b maps b coordinates to a; cameras in OpenCV axes",
            "T_world_base": m(self.T_world_base),
            "T_world_cam": {k: m(v) for k, v in self.T_world_cam.items()},
            "T_ee_cam": {k: m(v) for k, v in self.T_ee_cam.items()},
            "K": {k: m(v) for k, v in self.K.items()},
            "residual_px": {k: round(float(v), 4) for k, v in self.residual_px.items()},
            "source": self.source,
            "created_s": self.created_s,
        }


def save_calibration(path: str | Path, calibration: Calibration) -> Path:
    """Write ``calibration`` as JSON, atomically (a crash never leaves half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(calibration.to_json(), indent=1) + "\n"
    return write_file_atomic(path, text.encode())


def _pose(value, where: str) -> np.ndarray:
    T = np.asarray(value, dtype=np.float64)
    if not is_rigid(T, atol=1e-6):
        raise CalibrationError(f"{where}: not a rigid 4x4 transform: {value!r}")
    return T


def load_calibration(path: str | Path) -> Calibration:
    """Read a calibration file written by :func:`save_calibration`; checks every pose."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(
            f"{path}: no calibration file; run `graspsplats calibrate` first"
        ) from None
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path}: not valid JSON ({e})") from None
    if data.get("version") != CALIBRATION_VERSION:
        raise CalibrationError(
            f"{path}: calibration version {data.get('version')!r}, expected "
            f"{CALIBRATION_VERSION}; calibrate again"
        )
    try:
        return Calibration(
            T_world_base=_pose(data["T_world_base"], f"{path}: T_world_base"),
            T_world_cam={
                k: _pose(v, f"{path}: T_world_cam.{k}") for k, v in data["T_world_cam"].items()
            },
            T_ee_cam={k: _pose(v, f"{path}: T_ee_cam.{k}") for k, v in data["T_ee_cam"].items()},
            K={k: np.asarray(v, np.float64) for k, v in data.get("K", {}).items()},
            residual_px={k: float(v) for k, v in data.get("residual_px", {}).items()},
            source=str(data.get("source", "")),
            created_s=float(data.get("created_s", 0.0)),
        )
    except KeyError as e:
        raise CalibrationError(f"{path}: missing field {e}") from None


# ---------------------------------------------------------------------------- simulator
# The board ``graspsplats calibrate --sim`` lays on the simulated table. 60 mm squares: large
# enough for the fixed cameras a metre away to find every corner.
SIM_BOARD = CharucoBoard(square_m=0.06, marker_m=0.045)
SIM_BOARD_PLACEMENT = {"center_xy_m": (0.5, 0.0), "yaw_deg": 10.0}  # on the table, in view


def board_in_sim(board: CharucoBoard, image_dir: str | Path, **placement):
    """A ``BoardSpec`` for ``SimConfig.board``: the board image written to ``image_dir``."""
    import cv2

    from robot_io.sim.world import BoardSpec

    path = Path(image_dir) / f"charuco_{board.squares_x}x{board.squares_y}.png"
    cv2.imwrite(str(path), board.image())
    return BoardSpec(image_path=str(path), size_m=board.size_m, **placement)


def T_face_board(board: CharucoBoard) -> np.ndarray:
    """The OpenCV board frame in the simulated board face's frame (``SimWorld.T_world_board``).

    The image's top-left corner lies at (-w/2, +h/2) of the face, the squares start a border
    further in; columns run along +x, rows along -y, so the board's y and z are the face's -y
    and -z.
    """
    w, h = board.size_m
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[:3, 3] = (-w / 2 + board.margin_m, h / 2 - board.margin_m, 0.0)
    return T


def wrist_views_T_world_cam(
    T_world_board_center: np.ndarray, n: int = 10, height_m: float = 0.35, seed: int = 0
) -> np.ndarray:
    """``[n, 4, 4]`` wrist-camera poses looking at the board from varied tilts and turns.

    Hand-eye calibration needs rotations about different axes; these circle the board at
    15–30° off vertical, each turned about its optical axis by up to ±40°.
    """
    from robot_io.geometry import look_at

    rng = np.random.default_rng(seed)
    c = np.asarray(T_world_board_center)[:3, 3]
    out = []
    for k in range(n):
        a = 2 * math.pi * k / n
        tilt = math.radians(rng.uniform(15, 30))
        eye = c + height_m * np.array(
            [math.sin(tilt) * math.cos(a), math.sin(tilt) * math.sin(a), math.cos(tilt)]
        )
        T = look_at(eye, c, up=np.array([1.0, 0.0, 0.0]))
        roll = math.radians(rng.uniform(-40, 40))
        Rz = np.eye(4)
        Rz[:2, :2] = [[math.cos(roll), -math.sin(roll)], [math.sin(roll), math.cos(roll)]]
        out.append(T @ Rz)
    return np.stack(out)


@dataclass(frozen=True)
class SimCalibrationReport:
    calibration: Calibration
    errors: dict[str, tuple[float, float]]  # camera or "base" -> (translation m, rotation deg)
    views: int  # wrist views used for the hand-eye calibration


def calibrate_sim(world, robot, board: CharucoBoard, *, views: int = 10, settle_s: float = 0.5):
    """Calibrate the simulated cameras from the board in ``world`` and compare with the truth.

    Fixed cameras by solvePnP; the wrist camera by ``calibrateHandEye`` over ``views`` arm
    poses moved through franky (``robot``), each pose read back from franky after the arm
    settled; the base from the same observations. The true poses only score the result.
    """
    T_world_face = world.T_world_board
    T_world_board = T_world_face @ T_face_board(board)
    K = world.intrinsics()
    cal_world: dict[str, np.ndarray] = {}
    residual: dict[str, float] = {}
    errors: dict[str, tuple[float, float]] = {}
    for cam in world.config.fixed_cameras:
        f = world.render(cam.name, labels=False)
        T, rms = fixed_camera_pose(f.rgb, K, board, T_world_board)
        cal_world[cam.name], residual[cam.name] = T, rms
        errors[cam.name] = pose_error(T, f.T_world_cam)
    from robot_io.reach import ReachChecker

    fk = ReachChecker().fk
    home = robot.state().q
    T_base_world = np.linalg.inv(world.T_world_base)
    T_cam_ee = np.linalg.inv(world.T_ee_wrist)  # only to aim the camera, not to calibrate
    arm, seen, rms_all = [], [], []
    for T_world_cam in wrist_views_T_world_cam(T_world_face, views):
        robot.move(T_base_world @ T_world_cam @ T_cam_ee)
        world.wait_sim(settle_s)  # franky reports the commanded pose while the arm catches up
        f = world.render("wrist", labels=False)
        found = board_pose(f.rgb, K, board)
        if found is None:
            continue
        # The arm's pose from its measured joints: franky-sim reports the commanded EE pose,
        # which is off by degrees where the arm stopped short of a joint limit.
        arm.append(fk(robot.state().q))
        seen.append(found[0])
        rms_all.append(found[1])
    robot.move_joints(home)
    if len(arm) < 3:
        raise CalibrationError(f"the wrist camera saw the board in only {len(arm)} of {views}")
    T_ee_cam = hand_eye(arm, seen)
    residual["wrist"] = float(np.mean(rms_all))
    errors["wrist"] = pose_error(T_ee_cam, world.T_ee_wrist)
    T_world_base = T_world_board @ np.linalg.inv(base_to_board(arm, seen, T_ee_cam))
    errors["base"] = pose_error(T_world_base, world.T_world_base)
    cal = Calibration(
        T_world_base=T_world_base,
        T_world_cam=cal_world,
        T_ee_cam={"wrist": T_ee_cam},
        K={n: K for n in world.camera_names},
        residual_px=residual,
        source=f"franky-sim ChArUco {board.squares_x}x{board.squares_y} {board.dictionary}",
        created_s=time.time(),
    )
    return SimCalibrationReport(cal, errors, len(arm))
