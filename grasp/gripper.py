"""Parallel-jaw gripper geometry in the grasp frame: boxes for collision, sampling and drawing.

Grasp frame (``T_world_grasp``), the same as the Franka hand TCP (``fr3_hand_tcp`` in
franky-sim's ``fr3.urdf``, and franky-sim's end-effector frame):

- origin: the grasp centre, midway between the fingertip pads (the TCP);
- z: approach direction, from the palm towards the fingertips;
- y: closing axis, along which the fingers move (the left finger sits at +y);
- x = y × z: across the finger width.

The flange (``fr3_link8``) sits ``flange_to_tcp_m`` behind the TCP along -z and is turned by
``flange_yaw_rad`` about z: ``T_flange_grasp = Trans(0, 0, 0.1034) · Rz(-π/4)`` for the Franka
Hand. franky / franky-sim command the TCP (their default ``F_T_EE`` is that transform), so a
robot commands ``T_base_ee = T_base_world @ T_world_grasp @ T_grasp_ee`` with
``T_grasp_ee = I``; for a controller that commands the flange use
``T_grasp_ee = inv(T_flange_grasp(gripper))``.

Measured from franky-sim's ``fr3.xml`` / ``fr3.urdf`` (hand at ``fr3_link8``, fingers at hand
z = 0.0584, finger meshes 0–0.0539 m long, rubber pad box 17.5 × 15.2 × 18.5 mm centred at
finger z = 0.04525, hand collision hull x ±0.0316, y −0.104…0.1004, z −0.0259…0.066).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

# Order of the boxes returned by ``gripper_boxes`` (and written to the JSON asset).
BOX_NAMES: tuple[str, ...] = (
    "palm",
    "left_pad",
    "left_finger_base",
    "right_pad",
    "right_finger_base",
)


@dataclass(frozen=True)
class GripperConfig:
    """A parallel-jaw gripper as boxes; defaults are the Franka Hand (FR3)."""

    name: str = "franka_hand"
    """Name shown in the UI and written to the asset."""
    max_opening_m: float = 0.08
    """Largest distance between the pads' inner faces (2 × 0.04 finger travel)."""
    pad_width_m: float = 0.0175
    """Pad extent along x (finger width at the contact); also the closing region's width."""
    pad_height_m: float = 0.0185
    """Pad extent along z (from the fingertip back towards the palm); closing region depth."""
    pad_thickness_m: float = 0.0152
    """Pad extent along y, outwards from its inner (contact) face."""
    finger_width_m: float = 0.021
    """Finger body extent along x (the finger mesh is ±10.5 mm)."""
    finger_length_m: float = 0.0539
    """Finger from its root at the hand to the tip, along z."""
    finger_base_inset_m: float = 0.0025
    """How far the finger body behind the pad sits outwards of the pad's inner face."""
    finger_base_thickness_m: float = 0.0238
    """Finger body extent along y behind the pad (screw mount + diagonal part, to 26.3 mm)."""
    palm_size_m: tuple[float, float, float] = (0.0632, 0.2044, 0.092)
    """Hand housing (palm) box extents (x, y, z), from the collision hull."""
    palm_to_tcp_m: float = 0.0374
    """Distance from the palm's front face (where the fingers emerge) to the TCP along z."""
    tcp_to_tip_m: float = 0.0089
    """How far the fingertips reach past the TCP along z."""
    flange_to_tcp_m: float = 0.1034
    """Flange to TCP along z (franky's default F_T_EE translation for the Franka Hand)."""
    flange_yaw_rad: float = -np.pi / 4
    """Rotation of the TCP frame about the flange's z axis (Franka Hand: −45°)."""


FRANKA_HAND = GripperConfig()

# A UMI-like gripper (soft, long fingers on a hand-held or WSG-style mount). Approximate:
# measure your own hardware and pass a GripperConfig of it.
UMI_GRIPPER = GripperConfig(
    name="umi",
    max_opening_m=0.086,
    pad_width_m=0.022,
    pad_height_m=0.03,
    pad_thickness_m=0.012,
    finger_width_m=0.024,
    finger_length_m=0.09,
    finger_base_inset_m=0.004,
    finger_base_thickness_m=0.014,
    palm_size_m=(0.06, 0.16, 0.05),
    palm_to_tcp_m=0.075,
    tcp_to_tip_m=0.015,
    flange_to_tcp_m=0.14,
    flange_yaw_rad=0.0,
)

PRESETS: dict[str, GripperConfig] = {"franka_hand": FRANKA_HAND, "umi": UMI_GRIPPER}


def gripper_boxes(
    config: GripperConfig = FRANKA_HAND,
    opening_m: float | None = None,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes ``(center [3], half_extents [3])`` in the grasp frame, ordered as ``BOX_NAMES``.

    ``opening_m`` is the distance between the pads' inner faces (default: fully open).
    """
    w = config.max_opening_m if opening_m is None else float(opening_m)
    if not 0.0 <= w <= config.max_opening_m + 1e-9:
        raise ValueError(f"opening_m={w} must lie in [0, {config.max_opening_m}]")
    tip = config.tcp_to_tip_m
    pad_lo = tip - config.pad_height_m
    root = tip - config.finger_length_m
    px, py, pz = config.palm_size_m
    palm_top = -config.palm_to_tcp_m

    def box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        return (lo + hi) / 2.0, (hi - lo) / 2.0

    fx, bx = config.pad_width_m / 2.0, config.finger_width_m / 2.0
    y0, t = w / 2.0, config.pad_thickness_m
    b0, b1 = w / 2.0 + config.finger_base_inset_m, config.finger_base_thickness_m
    return [
        box((-px / 2, -py / 2, palm_top - pz), (px / 2, py / 2, palm_top)),
        box((-max(fx, bx), y0, pad_lo), (max(fx, bx), y0 + t, tip)),
        box((-bx, b0, root), (bx, b0 + b1, pad_lo)),
        box((-max(fx, bx), -y0 - t, pad_lo), (max(fx, bx), -y0, tip)),
        box((-bx, -b0 - b1, root), (bx, -b0, pad_lo)),
    ]


def box_bounds(
    config: GripperConfig = FRANKA_HAND,
    opening_m: float | None = None,
    margin_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper corners ``[B, 3]`` of the gripper boxes, grown by ``margin_m``."""
    boxes = gripper_boxes(config, opening_m)
    c = np.stack([b[0] for b in boxes])
    h = np.stack([b[1] for b in boxes]) + margin_m
    return c - h, c + h


def closing_region(config: GripperConfig = FRANKA_HAND) -> tuple[np.ndarray, np.ndarray]:
    """Lower/upper corners [3] of the region between the pads (fully open) in the grasp frame."""
    w = config.max_opening_m
    lo = np.array([-config.pad_width_m / 2, -w / 2, config.tcp_to_tip_m - config.pad_height_m])
    hi = np.array([config.pad_width_m / 2, w / 2, config.tcp_to_tip_m])
    return lo, hi


def T_flange_grasp(config: GripperConfig = FRANKA_HAND) -> np.ndarray:
    """``[4, 4]`` pose of the grasp (TCP) frame in the robot flange frame."""
    c, s = np.cos(config.flange_yaw_rad), np.sin(config.flange_yaw_rad)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[2, 3] = config.flange_to_tcp_m
    return T


def box_corners(
    center: np.ndarray,  # [3]
    half_extents: np.ndarray,  # [3]
) -> np.ndarray:
    """The 8 corners ``[8, 3]`` of an axis-aligned box (bit i of the index picks the sign)."""
    signs = np.array([[(k >> i) & 1 for i in range(3)] for k in range(8)], dtype=np.float64)
    return center + (2.0 * signs - 1.0) * half_extents


def gripper_asset(config: GripperConfig = FRANKA_HAND) -> dict:
    """A JSON-able description of the gripper for the UI: config and named boxes."""
    boxes = gripper_boxes(config)
    return {
        "name": config.name,
        "frame": "grasp (TCP): z approach (palm->fingertips), y closing axis, origin between pads",
        "units": "m",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
        "T_flange_grasp": T_flange_grasp(config).tolist(),
        "boxes": [
            {"name": n, "center": c.tolist(), "half_extents": h.tolist()}
            for n, (c, h) in zip(BOX_NAMES, boxes, strict=True)
        ],
    }
