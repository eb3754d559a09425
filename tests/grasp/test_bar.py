"""Hands on a thin bar (a drawer's handle) from its Gaussians (``grasp.bar``), and the
place into an opened drawer computed from its front (``app.drawer_spot``)."""

from __future__ import annotations

import numpy as np

from app.drawer_spot import DrawerSpotConfig, spot_in_drawer
from grasp.bar import bar_grasps, bar_section, front_normal

N = np.array([-1.0, 0.0, 0.0])  # out of the front, towards the robot
CENTRE = np.array([0.45, -0.42, 0.10])  # the bar's middle; the table is at z = 0


def _grid(lo, hi, step=0.003) -> np.ndarray:  # [K, 3] points filling the box lo..hi
    axes = [np.arange(a, b + 1e-9, step) if b > a else np.array([a]) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _drawer():
    """A 10 cm bar (12 mm square) 35 mm off a front panel, on a table: Gaussians on the
    bar's outer face and top (what front views see), the front's face, the table."""
    c = CENTRE
    face = _grid(
        (c[0] - 0.006, c[1] - 0.05, c[2] - 0.006), (c[0] - 0.006, c[1] + 0.05, c[2] + 0.006)
    )
    top = _grid(
        (c[0] - 0.006, c[1] - 0.05, c[2] + 0.006), (c[0] + 0.006, c[1] + 0.05, c[2] + 0.006)
    )
    front = _grid((c[0] + 0.029, c[1] - 0.14, 0.01), (c[0] + 0.029, c[1] + 0.14, 0.15), 0.01)
    table = _grid((0.2, -0.7, 0.0), (0.8, -0.1, 0.0), 0.01)
    return np.vstack([face, top]), front, table


def test_the_bar_section_and_the_front_give_the_bar_and_the_way_the_drawer_opens():
    bar, front, _ = _drawer()
    n = front_normal(front, N + np.array([0.0, 0.3, 0.0]))  # a rough guess only signs it
    np.testing.assert_allclose(n, N, atol=1e-6)
    sec = bar_section(bar, n)
    np.testing.assert_allclose(sec.centre, CENTRE, atol=0.002)
    assert abs(sec.axis[1]) > 0.99 and abs(sec.closing[2]) > 0.99  # along y; across is up
    assert abs(sec.face_m - 0.006) < 0.002 and abs(sec.length_m - 0.1) < 0.005
    assert "need 5" in bar_section(bar[:3], n)
    assert front_normal(front[:5], N) is None  # too few to be a panel


def test_hands_close_across_the_bar_and_the_level_one_meets_the_table():
    bar, front, table = _drawer()
    sec = bar_section(bar, N)
    others = np.vstack([front, table])
    res = bar_grasps(sec, N, others, np.ones(len(others)))
    assert res.grasps, res.reason
    for g in res.grasps:
        assert abs(g.closing_axis @ sec.axis) < 1e-9  # across the bar
        assert g.approach @ -N > np.cos(np.deg2rad(30.5))  # into the front
    pitches = {round(float(np.degrees(np.arcsin(-g.approach[2])))) for g in res.grasps}
    # Level, the hand's 20 cm housing reaches 10 cm below the bar: onto the table.
    assert 0 not in pitches and 15 in pitches, pitches
    # Without the table, the level hand is free too.
    free = bar_grasps(sec, N, front, np.ones(len(front)))
    assert 0 in {round(float(np.degrees(np.arcsin(-g.approach[2])))) for g in free.grasps}
    # A board right behind the bar leaves no hand.
    wall = _grid((CENTRE[0] + 0.008, -0.5, 0.05), (CENTRE[0] + 0.008, -0.34, 0.16), 0.004)
    blocked = bar_grasps(sec, N, np.vstack([others, wall]), np.ones(len(others) + len(wall)))
    assert not blocked.grasps and "collides" in blocked.reason


def test_the_place_into_an_opened_drawer_fits_between_the_carcass_and_the_front():
    _, front, _ = _drawer()
    opened = front + N * 0.17  # the front as a 17 cm pull leaves it
    rng = np.random.default_rng(0)
    mug = np.c_[rng.uniform(-0.06, 0.06, (200, 2)), np.zeros(200)][:, :2]  # 12 cm across
    x, y, z = spot_in_drawer(opened, N, 0.17, mug)
    s_out = opened[:, 0].min()  # the front's seen face, along n = -x
    # Between where the front stood shut and its inner face now, with the clearance.
    cfg = DrawerSpotConfig()
    assert s_out + cfg.front_thickness_m + 0.06 <= x <= front[:, 0].min() - 0.06
    assert abs(y - CENTRE[1]) < 0.01  # across: in the middle of the front
    assert abs(z - (0.01 + cfg.floor_m)) < 0.002  # the front's lower edge plus the floor
    short = spot_in_drawer(front + N * 0.10, N, 0.10, mug)
    assert isinstance(short, str) and "open it further" in short, short
    assert "need 10" in spot_in_drawer(opened[:3], N, 0.17, mug)
