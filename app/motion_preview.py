"""The motion preview: a plan as the arm would follow it, before the operator approves it.

:func:`motion_preview` poses the FR3 at every step of a :class:`robot_io.plans.Plan` with the
project's own inverse kinematics (:meth:`robot_io.reach.ReachChecker.check_plan`, the same
check that refuses a plan before it runs, seeded from the arm's joints now), says how wide
the gripper is at each step, and measures how close the hand (the gripper's boxes,
:mod:`grasp.gripper`) comes to the other Gaussians of the scene and the table over each
step's motion. A step closer than :attr:`PreviewConfig.margin_m` is flagged and names what
it comes close to. Nothing here moves anything: it is arithmetic on the plan.

The hand is the part modelled; the arm's links and an object carried in the hand are not
(the grasp's Gaussians are left out of the obstacles: the hand is meant to touch them).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from grasp.gripper import FRANKA_HAND, GripperConfig, box_corners, gripper_boxes
from robot_io.plans import Close, Move, MoveJoints, Open, Plan, Wait

TABLE = "the table"
UNLISTED = "other Gaussians"  # Gaussians of no object the scene lists


@dataclass(frozen=True)
class PreviewConfig:
    """How the preview measures a plan's clearance."""

    # A step whose hand comes closer than this to another Gaussian or the table is flagged:
    # a rendered surface lies ~3 mm off the true one, and the arm ends a transit move up to
    # ~6 mm off its target (franky-sim's mended arm, robot_io.sim). [m]
    margin_m: float = 0.01
    # Distances beyond this are not measured (the step is clear by more than it) [m]
    reach_m: float = 0.05
    min_opacity: float = 0.02  # fainter Gaussians are no obstacle (the page does not draw them)
    # Gaussians of no listed object lower than this over the table top are the table's [m]
    table_band_m: float = 0.005
    gripper: GripperConfig = field(default_factory=lambda: FRANKA_HAND)


@dataclass(frozen=True)
class Obstacles:
    """What the hand must keep clear of, in the world frame."""

    points_world: np.ndarray  # [M, 3] Gaussian centres
    group: np.ndarray  # [M] int: index into names
    names: tuple[str, ...]  # what each group is ("mug-1", "other Gaussians")
    table_height_m: float | None = None  # the table top's z (None: no table known)
    table_min_xy_m: tuple[float, float] = (-math.inf, -math.inf)  # its extent [m]
    table_max_xy_m: tuple[float, float] = (math.inf, math.inf)
    cell_m: float = 0.01  # the points are searched cell by cell, cells this big [m]

    def __post_init__(self) -> None:
        # The points sorted by cell: cell k holds points[starts[k]:starts[k + 1]].
        p = np.asarray(self.points_world, dtype=np.float64).reshape(-1, 3)
        keys = np.floor(p / self.cell_m).astype(np.int64)
        cells, inverse = np.unique(keys, axis=0, return_inverse=True)
        order = np.argsort(inverse.reshape(-1), kind="stable")
        counts = np.bincount(inverse.reshape(-1), minlength=len(cells))
        object.__setattr__(self, "points_world", p[order])
        object.__setattr__(self, "group", np.asarray(self.group, np.int64).reshape(-1)[order])
        object.__setattr__(self, "cell_centres", (cells + 0.5) * self.cell_m)  # [K, 3]
        object.__setattr__(self, "cell_starts", np.concatenate([[0], np.cumsum(counts)]))


def scene_obstacles(
    means: np.ndarray,  # [N, 3] world
    opacities: np.ndarray,  # [N] in [0, 1]
    objects: Sequence[tuple[str, np.ndarray]] = (),  # (name, indices [K] into the N)
    exclude: np.ndarray | None = None,  # [N] bool: not obstacles (the grasped object)
    table: tuple[float, tuple[float, float], tuple[float, float]] | None = None,
    # (height_m, centre xy, size xy) of the table top
    config: PreviewConfig = PreviewConfig(),
) -> Obstacles:
    """The obstacles of a scene: its visible Gaussians less ``exclude``, each named by the
    listed object it belongs to or as :data:`UNLISTED`; and the table top as a plane, at
    ``table_band_m`` over it, for the Gaussians of no object below that."""
    means = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    n = len(means)
    keep = np.asarray(opacities, dtype=np.float64).reshape(-1) >= config.min_opacity
    if exclude is not None:
        keep &= ~np.asarray(exclude, dtype=bool).reshape(-1)
    names = [UNLISTED]
    group = np.zeros(n, dtype=np.int64)
    listed = np.zeros(n, dtype=bool)
    for name, idx in objects:
        idx = np.asarray(idx, dtype=np.int64)
        idx = idx[(idx >= 0) & (idx < n)]
        group[idx], listed[idx] = len(names), True
        names.append(name)
    height = None
    if table is not None:
        # The table's own Gaussians (most of a scene's) are stood for by its top, raised
        # to where they reach: never more clearance than they leave, and far fewer points.
        height = float(table[0]) + config.table_band_m
        keep &= listed | (means[:, 2] >= height)
    kw = {}
    if table is not None:
        c, s = np.asarray(table[1], np.float64), np.asarray(table[2], np.float64)
        kw = {"table_min_xy_m": tuple(c - s / 2), "table_max_xy_m": tuple(c + s / 2)}
    return Obstacles(means[keep], group[keep], tuple(names), height, **kw)


NO_OBSTACLES = Obstacles(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), ())


@dataclass(frozen=True)
class KeyPose:
    """The arm after one step of the plan (or at the start)."""

    step: int  # index into plan.steps; -1: where the arm starts
    label: str  # the step's label ("approach"), "start"
    op: str  # start | move | joints | open | close | wait
    q_rad: np.ndarray  # [7] joints [rad]
    T_world_ee: np.ndarray  # [4, 4] the hand (TCP)
    width_m: float  # the gripper's opening [m] (a close: the object's width, where it stops)
    closed: bool  # the gripper closed on something (after a Close, until an Open)
    clearance_m: float  # least hand-to-obstacle distance over the step (inf: > reach_m) [m]
    nearest: str  # what that is ("" when nothing is within reach_m)
    flagged: bool  # closer than the margin

    def hand(self) -> str:
        """ "open 80 mm", "closed on 30 mm"."""
        mm = self.width_m * 1000
        return f"closed on {mm:.0f} mm" if self.closed else f"open {mm:.0f} mm"

    def describe(self, margin_m: float) -> str:
        """ "approach: 4 mm from the table (margin 10 mm)"."""
        if not math.isfinite(self.clearance_m):
            return f"{self.label}: clear"
        mm = self.clearance_m * 1000
        near = f"{mm:.0f} mm from {self.nearest}" if mm > 0.5 else f"touches {self.nearest}"
        return f"{self.label}: {near}" + (
            f" (margin {margin_m * 1000:.0f} mm)" if self.flagged else ""
        )


@dataclass(frozen=True)
class MotionPreview:
    """A plan posed step by step; ``poses[0]`` is the start, ``poses[k]`` after step k-1."""

    plan_hash: str
    poses: tuple[KeyPose, ...]
    q_path: np.ndarray  # [K, 7] every IK sample along the plan, for playing it
    width_path_m: np.ndarray  # [K] the gripper's opening at each sample [m]
    pose_of_sample: np.ndarray  # [K] int: the key pose each sample leads to
    margin_m: float
    seconds: float  # how long it took to compute [s]

    @property
    def flagged(self) -> tuple[KeyPose, ...]:
        return tuple(p for p in self.poses if p.flagged)

    def sample_of_pose(self, k: int) -> int:
        """The sample where key pose ``k`` is reached (its last)."""
        return int(np.flatnonzero(self.pose_of_sample == k)[-1])


def motion_preview(
    plan: Plan,
    q_start: np.ndarray,  # [7] the arm's joints now [rad]
    checker,  # robot_io.reach.ReachChecker: the IK the reach check uses
    obstacles: Obstacles = NO_OBSTACLES,
    config: PreviewConfig = PreviewConfig(),
    *,
    T_base_ee_start: np.ndarray | None = None,  # [4, 4] the hand now, as the robot reports it
    width_start_m: float | None = None,  # the gripper now (None: fully open)
) -> MotionPreview:
    """``plan`` posed at every step from ``q_start`` (see the module docstring).

    Raises :class:`robot_io.reach.PlanRefusedError` (a ValueError naming the step) for a
    plan the arm cannot follow, and ValueError for joints that are not 7 finite angles."""
    t0 = time.perf_counter()
    report = checker.check_plan(plan, q_start, T_base_ee_start)
    g = config.gripper
    width = g.max_opening_m if width_start_m is None else float(width_start_m)
    width = float(np.clip(width, 0.0, g.max_opening_m))
    closed = False
    T_wb = np.asarray(plan.T_world_base, dtype=np.float64)
    q_path, ends = report.q_path, report.motion_ends
    start_T = T_wb @ checker.fk(q_path[0])
    c0, n0 = _clearance([start_T], width, obstacles, config)
    poses = [KeyPose(-1, "start", "start", q_path[0], start_T, width, False, c0, n0, False)]
    qs, widths, owner = [q_path[0]], [width], [0]
    motion, done = 0, 0  # the next motion's index; the last sample of q_path passed
    for i, step in enumerate(plan.steps):
        if isinstance(step, (Move, MoveJoints)):
            seg = q_path[done + 1 : ends[motion] + 1]  # [S, 7] along the move
            done, motion = ends[motion], motion + 1
            op = "move" if isinstance(step, Move) else "joints"
        else:  # the hand stays where it is
            seg = q_path[done : done + 1]
            if isinstance(step, Open):
                width, closed, op = float(np.clip(step.width_m, 0, g.max_opening_m)), False, "open"
            elif isinstance(step, Close):
                width = float(np.clip(step.expected_width_m, 0, g.max_opening_m))
                closed, op = True, "close"
            else:
                op = "wait" if isinstance(step, Wait) else type(step).__name__.lower()
        Ts = [T_wb @ checker.fk(q) for q in seg]
        c, near = _clearance(Ts, width, obstacles, config)
        key = len(poses)
        poses.append(
            KeyPose(i, step.label, op, seg[-1], Ts[-1], width, closed, c, near, c < config.margin_m)
        )
        qs.extend(seg)
        widths += [width] * len(seg)
        owner += [key] * len(seg)
    return MotionPreview(
        plan.content_hash(),
        tuple(poses),
        np.stack(qs),
        np.asarray(widths),
        np.asarray(owner, dtype=np.int64),
        config.margin_m,
        time.perf_counter() - t0,
    )


def _clearance(
    Ts_world_ee: Sequence[np.ndarray],  # S x [4, 4] hand poses along the step
    width_m: float,
    obs: Obstacles,
    config: PreviewConfig,
) -> tuple[float, str]:
    """The least distance from the gripper's boxes to the obstacles over the poses, and
    what it is (inf, "" when nothing lies within ``config.reach_m``).

    Exact, cell by cell: a cell whose centre lies further from the hand than the nearest
    cell's centre by more than a cell's diagonal holds no point nearer than that one's."""
    boxes = gripper_boxes(config.gripper, width_m)
    centres = np.stack([c for c, _ in boxes])  # [B, 3] in the hand (TCP) frame
    halves = np.stack([h for _, h in boxes])  # [B, 3]
    corners = np.concatenate([box_corners(c, h) for c, h in boxes])  # [8B, 3]
    half_diag = math.sqrt(3.0) * obs.cell_m / 2
    reach = np.linalg.norm(corners, axis=1).max() + config.reach_m + half_diag
    best, name = math.inf, ""
    cells = np.arange(len(obs.cell_centres))
    if len(cells):  # the cells the step's hand can come near
        tcp = np.stack([T[:3, 3] for T in Ts_world_ee])  # [S, 3]
        cc = obs.cell_centres
        cells = cells[np.all((cc >= tcp.min(0) - reach) & (cc <= tcp.max(0) + reach), axis=1)]
    for T in Ts_world_ee:
        if best == 0.0:  # touching: nothing comes nearer
            break
        R, t = T[:3, :3], T[:3, 3]
        if len(cells):
            d = _box_distance((obs.cell_centres[cells] - t) @ R, centres, halves)  # [K]
            bound = min(config.reach_m, float(d.min()) + half_diag)
            near = cells[d - half_diag <= min(bound, best)]
            if len(near):
                idx = _cell_points(obs, near)
                dp = _box_distance((obs.points_world[idx] - t) @ R, centres, halves)  # [m]
                k = int(np.argmin(dp))
                if dp[k] < best:
                    best, name = float(dp[k]), obs.names[int(obs.group[idx[k]])]
        if obs.table_height_m is not None:
            c_world = corners @ R.T + t  # [8B, 3]
            xy0, xy1 = np.asarray(obs.table_min_xy_m), np.asarray(obs.table_max_xy_m)
            over = np.all((c_world[:, :2] >= xy0) & (c_world[:, :2] <= xy1), axis=1)
            if over.any():
                h = max(0.0, float(c_world[over, 2].min()) - obs.table_height_m)
                if h < best:
                    best, name = h, TABLE
    if best > config.reach_m:
        return math.inf, ""
    return best, name


def _box_distance(
    p: np.ndarray,  # [M, 3] in the boxes' frame
    centres: np.ndarray,  # [B, 3]
    halves: np.ndarray,  # [B, 3] half extents
) -> np.ndarray:  # [M] distance to the nearest box (0 inside one)
    off = np.maximum(np.abs(p[:, None, :] - centres) - halves, 0.0)  # [M, B, 3]
    return np.sqrt(np.einsum("mbk,mbk->mb", off, off).min(axis=1))


def _cell_points(obs: Obstacles, cells: np.ndarray) -> np.ndarray:  # [K] -> [m] indices
    starts, ends = obs.cell_starts[cells], obs.cell_starts[cells + 1]
    n = ends - starts
    return np.repeat(starts - np.cumsum(n) + n, n) + np.arange(int(n.sum()))


def preview_md(preview: MotionPreview) -> str:
    """The preview's steps for the panel, the flagged ones marked and named."""
    lines = []
    for k, p in enumerate(preview.poses):
        text = p.describe(preview.margin_m)
        lines.append(f"- {k}. {'🔴 **' + text + '**' if p.flagged else text} · hand {p.hand()}")
    return "\n".join(lines)


def preview_words(preview: MotionPreview) -> str:
    """The preview in a line: the flagged steps, or that every step is clear."""
    bad = preview.flagged
    margin = f"{preview.margin_m * 1000:.0f} mm"
    if not bad:
        return f"every step keeps {margin} from the other Gaussians and the table"
    what = ", ".join(p.describe(preview.margin_m).split(" (margin")[0] for p in bad)
    n = len(bad)
    return f"{n} step{'s' if n > 1 else ''} closer than {margin}: {what}"
