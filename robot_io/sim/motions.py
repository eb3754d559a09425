"""Person-like motions of simulated objects: the increments a script feeds ``SimWorld.perturb``.

A motion here is a list of increments [4,4], each in world axes about the object's origin
(``perturb`` turns the object about its origin, then shifts it), applied one per camera
frame. Pure functions of numpy arrays, except :func:`drawer_pose`, which reads the world.

- :func:`motion_increments`: the named motions of ``graspsplats track`` and the benches
  (easy = translate 10 cm along +y, medium = turn 180° about the vertical, hard = both,
  10 cm and 90°), along a smoothstep profile;
- :func:`motion_transform`: one named motion as a whole [4,4];
- :func:`slerp_increments`: any world motion [4,4] in equal steps (rotation by slerp,
  translation linear), as ``SimSource.move_object`` moves an object;
- :func:`smoothstep`: the progress profile, for motions of one number (a drawer's opening);
- :func:`occluder_xy`: where to stand an occluder that hides part of the moved object.
"""

from __future__ import annotations

import math

import numpy as np

# Per motion: translation [m] (world x, y) and turn about the vertical [deg].
TRANSLATE_M: dict[str, tuple[float, float]] = {
    "easy": (0.0, 0.10),
    "medium": (0.0, 0.0),
    "hard": (0.0, 0.10),
}
TURN_DEG: dict[str, float] = {"easy": 0.0, "medium": 180.0, "hard": 90.0}
MOTIONS: tuple[str, ...] = tuple(TURN_DEG)


def _rot_z(deg: float) -> np.ndarray:  # [4,4] turn about +z
    a = math.radians(deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    return T


def smoothstep(steps: int) -> np.ndarray:  # [steps] progress in (0, 1]
    """Progress after each of ``steps`` steps along ``3u² - 2u³`` (ends at 1)."""
    u = np.linspace(0.0, 1.0, steps + 1)[1:]
    return 3 * u**2 - 2 * u**3


def motion_increments(motion: str, steps: int) -> list[np.ndarray]:  # steps x [4,4]
    """``perturb`` increments [4,4] (world axes about the object origin) of the named
    smoothstep ``motion`` (one of :data:`MOTIONS`) in ``steps`` steps."""
    u = np.linspace(0.0, 1.0, steps + 1)
    s = 3 * u**2 - 2 * u**3
    ds = np.diff(s)
    translate = TRANSLATE_M[motion]
    turn = TURN_DEG[motion]
    out = []
    for d in ds:
        T = _rot_z(turn * d)
        T[0, 3], T[1, 3] = translate[0] * d, translate[1] * d
        out.append(T)
    return out


def motion_transform(motion: str, sign: float = 1.0, steps: int = 30) -> np.ndarray:  # [4,4]
    """The whole world motion [4,4] (about the object's origin) of the named ``motion``,
    composed from its increments; ``sign`` flips the translation's direction."""
    R, t = np.eye(3), np.zeros(3)
    for inc in motion_increments(motion, steps):  # perturb: rotate about the origin, then shift
        R = inc[:3, :3] @ R
        t = t + inc[:3, 3]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, sign * t
    return T


def slerp_increments(T: np.ndarray, steps: int) -> list[np.ndarray]:  # steps x [4,4]
    """The world motion ``T`` [4,4] (about the object's origin) in ``steps`` equal steps:
    after step k of n the object has turned by slerp(k/n) of ``T``'s rotation and moved by
    k/n of its translation. Returns the ``perturb`` increment [4,4] of each step (from the
    pose after the step before)."""
    from scipy.spatial.transform import Rotation, Slerp

    T = np.asarray(T, dtype=np.float64)
    ends = Rotation.concatenate([Rotation.identity(), Rotation.from_matrix(T[:3, :3])])
    slerp = Slerp([0.0, 1.0], ends)
    done = np.eye(4)
    out = []
    for k in range(1, steps + 1):
        a = k / steps
        target = np.eye(4)
        target[:3, :3] = slerp(a).as_matrix()
        target[:3, 3] = a * T[:3, 3]
        # perturb composes about the object's origin: the increment since the last step.
        inc = np.eye(4)
        inc[:3, :3] = target[:3, :3] @ done[:3, :3].T
        inc[:3, 3] = target[:3, 3] - done[:3, 3]
        out.append(inc)
        done = target
    return out


def occluder_xy(
    start_xy: np.ndarray,  # [2] the moved object's start position, world [m]
    camera_xy: np.ndarray,  # [2] the camera's position, world [m]
    motion: str = "hard",
    gap_m: float = 0.11,
) -> np.ndarray:  # [2] world [m]
    """Where to stand an occluder: between the camera and the object's end position after
    ``motion``'s translation, ``gap_m`` from that end (close enough to hide part of it)."""
    end = start_xy + np.array(TRANSLATE_M[motion])
    cam = np.array(camera_xy)
    d = (cam - end) / np.linalg.norm(cam - end)
    return end + gap_m * d


def drawer_pose(world, cabinet: str = "drawer") -> np.ndarray:  # [4,4]
    """``T_world_drawer`` [4,4] of the cabinet ``cabinet`` in the ``SimWorld`` ``world``:
    the drawer body (it slides along the cabinet's +x)."""
    import mujoco

    from robot_io.sim.objects import GEOM_SEP

    bid = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, f"{cabinet}{GEOM_SEP}drawer")
    return world.body_pose(bid)
