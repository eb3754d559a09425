"""The simulated FR3's contact reflex: the net contact force on the arm (robot_io.sim.reflex)."""

from __future__ import annotations

import numpy as np

from robot_io.sim.reflex import external_force_n


def _frame(normal) -> np.ndarray:
    """[3, 3] a contact frame whose first row (the normal, geom1 -> geom2) is ``normal``."""
    n = np.asarray(normal, dtype=float)
    t = np.cross(n, [0.0, 0.0, 1.0] if abs(n[2]) < 0.9 else [1.0, 0.0, 0.0])
    t /= np.linalg.norm(t)
    return np.stack([n, t, np.cross(n, t)])


def test_a_squeeze_cancels_and_a_press_is_felt() -> None:
    # The two fingers squeeze an object with 40 N each: the forces on the arm cancel (a grasp
    # is no collision). In the first contact the finger is geom1, in the second geom2.
    frames = np.stack([_frame([1.0, 0, 0]), _frame([1.0, 0, 0])])
    forces = np.array([[40.0, 0, 0], [40.0, 0, 0]])
    np.testing.assert_allclose(
        external_force_n(frames, forces, np.array([False, True])), 0.0, atol=1e-12
    )
    # The hand (geom1) presses down on a block (normal from the hand to the block: -z) with
    # 50 N: the block pushes the hand up with 50 N.
    up = external_force_n(_frame([0, 0, -1.0])[None], np.array([[50.0, 0, 0]]), np.array([False]))
    np.testing.assert_allclose(up, [0.0, 0.0, 50.0], atol=1e-12)
    # Friction (the tangential components) counts too: in world axes, through the frame.
    f = external_force_n(_frame([0, 0, 1.0])[None], np.array([[10.0, 3.0, 4.0]]), np.array([True]))
    np.testing.assert_allclose(np.linalg.norm(f), np.sqrt(125.0))
