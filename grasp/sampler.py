"""Antipodal grasp proposals directly on Gaussian centres (GPG-style), vectorised.

Pipeline (Ji et al., CoRL 2024, §3.2): workspace = the part's box grown by the largest
Gaussian axis and the hand's reach; sample points of the part; local frame from
``M(p) = Σ n nᵀ``; a grid of hands over (rotation φ about the curvature axis, offset along
the closing axis); each hand starts with its fingertips ``init_bite_m`` past the point and
is pushed along its approach until a finger or the palm would touch any scene point (the
largest advance is found analytically); keep hands that collide with nothing, stay above the
table, hold at least ``min_points`` part points between the pads and whose two contacts are
antipodal within the friction cone; score, rank, suppress near-duplicates.

Grasp frame: see ``grasp.gripper`` (z approach, y closing axis, origin = TCP between pads).

Two implementations share every stage but the two heavy ones (hand push + collision, and the
closing-region statistics): ``FastHands`` here (numpy over all (point, sample, orientation,
placement) pairs at once) and ``grasp.reference.LoopHands`` (plain loops), which a test holds
this one against.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from grasp.config import GraspConfig
from grasp.explain import Try, checked, too_wide
from grasp.frames import (
    canonical_frames,
    hand_axes,
    normal_covariances,
    orientation_angles,
    placement_offsets,
)
from grasp.gripper import BOX_NAMES, box_bounds, box_corners, closing_region, gripper_boxes
from grasp.kernels import closing_tier, pair_starts, push_tier, tier_entries
from grasp.normals import compute_normals, orient_normals
from grasp.types import SCORE_TERMS, STAGES, Grasp, GraspResult
from robot_io.geometry import unit, voxel_groups, voxel_means
from robot_io.suggestion import round_down, round_up


@dataclass
class Problem:
    """Everything the hand evaluators need, in the workspace (collision) cloud's indices."""

    points: np.ndarray  # [M, 3] workspace scene points (collision cloud)
    normals: np.ndarray  # [M, 3] their oriented unit normals
    is_part: np.ndarray  # [M] bool
    samples: np.ndarray  # [S] indices into points (sampled part points)
    basis: np.ndarray  # [S, 3, 3] rows a, e1 = -normal, e2
    phis: np.ndarray  # [O]
    deltas: np.ndarray  # [P] closing-axis offsets of the hand centre
    allowed: np.ndarray  # [S, O] bool: approach direction acceptable
    box_lo: np.ndarray  # [B, 3] gripper boxes (grown by the margin), grasp frame
    box_hi: np.ndarray  # [B, 3]
    region_lo: np.ndarray  # [3] closing region between the pads
    region_hi: np.ndarray  # [3]
    t0: float  # start position of the TCP along the approach, from the sample
    max_advance: float
    palm_points: np.ndarray  # [Mp, 3] coarser voxel cloud the palm box is tested against
    box_tier: np.ndarray  # [B] 0: box tested against ``points``, 1: against ``palm_points``
    contact_tol: float


@dataclass
class HandStats:
    """Closing-region statistics of the collision-free hands (arrays over H hands)."""

    n_part: np.ndarray  # [H] part points between the pads
    n_all: np.ndarray  # [H] scene points between the pads
    y_min: np.ndarray  # [H] extreme closing-axis coordinates (hand frame)
    y_max: np.ndarray  # [H]
    c_left: np.ndarray  # [H, 3] mean world position of the +y contact points
    c_right: np.ndarray  # [H, 3]
    n_left: np.ndarray  # [H, 3] sum of contact normals, each flipped to face +y of the hand
    n_right: np.ndarray  # [H, 3]
    part_left: np.ndarray  # [H] share of the +y contact points that are the part
    part_right: np.ndarray  # [H]


def _as_points(name: str, a, n: int | None = None) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must be [N, 3], got shape {a.shape}")
    if n is not None and len(a) != n:
        raise ValueError(f"{name} holds {len(a)} rows but means holds {n}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} holds NaN or infinite values")
    return a


def _part_indices(part_mask, n: int) -> np.ndarray:
    m = np.asarray(part_mask)
    if m.dtype == bool:
        if m.shape != (n,):
            raise ValueError(f"part_mask must be a [{n}] bool mask or indices, got {m.shape}")
        return np.flatnonzero(m)
    if m.size == 0:
        return np.zeros(0, dtype=np.int64)
    if m.ndim != 1 or not np.issubdtype(m.dtype, np.integer):
        raise ValueError(f"part_mask must be a [{n}] bool mask or 1-D integer indices")
    if m.min() < 0 or m.max() >= n:
        raise ValueError(f"part_mask indices must lie in [0, {n})")
    return np.unique(m.astype(np.int64))


def hand_reach(
    lo: np.ndarray,  # [B, 3]
    hi: np.ndarray,  # [B, 3]
    delta_max: float,
    t0: float,
    adv: float,
    axes: tuple[int, ...] = (0, 1, 2),
) -> float:
    """Largest distance (over ``axes``) from the sample to any box corner of any hand."""
    corners = np.concatenate([box_corners((l + h) / 2, (h - l) / 2) for l, h in zip(lo, hi)])
    best = 0.0
    for dy in (-delta_max, delta_max):
        for dz in (t0, t0 + adv):
            c = (corners + np.array([0.0, dy, dz]))[:, list(axes)]
            best = max(best, float(np.linalg.norm(c, axis=1).max()))
    return best


def voxelise(
    points: np.ndarray,  # [M, 3]
    normals: np.ndarray | None,  # [M, 3]
    is_part: np.ndarray,  # [M] bool
    voxel_m: float,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Merge points per voxel: mean position, mean (renormalised) normal, majority part."""
    if voxel_m <= 0 or len(points) == 0:
        return points, normals, is_part
    group, counts = voxel_groups(points, voxel_m)
    pts = voxel_means(points, group, counts)
    part = voxel_means(is_part[:, None].astype(np.float64), group, counts)[:, 0] >= 0.5
    nrm = None if normals is None else unit(voxel_means(normals, group, counts))
    return pts, nrm, part


def prepare(
    means: np.ndarray,
    part_mask: np.ndarray,
    *,
    normals: np.ndarray | None,
    quats: np.ndarray | None,
    log_scales: np.ndarray | None,
    camera_positions: np.ndarray | None,
    config: GraspConfig,
    normals_oriented: bool = False,
    rng: np.random.Generator,
    timings: dict[str, float],
    frames_fn=None,
) -> tuple[Problem | None, dict[str, int], str | None]:
    """Validate the input, build the workspace cloud, sample points and local frames."""
    t = time.perf_counter()
    means = _as_points("means", means)
    n = len(means)
    idx = _part_indices(part_mask, n)
    counts = {"part_points": len(idx)}
    if normals is not None:
        normals = _as_points("normals", normals, n)
    if (quats is None) != (log_scales is None):
        raise ValueError("quats and log_scales go together (both or neither)")
    if quats is not None:
        quats = np.asarray(quats, dtype=np.float64)
        log_scales = np.asarray(log_scales, dtype=np.float64)
        if quats.shape != (n, 4) or not np.all(np.isfinite(quats)):
            raise ValueError(f"quats must be finite [{n}, 4] (wxyz), got {quats.shape}")
        if log_scales.shape != (n, 3) or not np.all(np.isfinite(log_scales)):
            raise ValueError(f"log_scales must be finite [{n}, 3], got {log_scales.shape}")
    if camera_positions is not None:
        camera_positions = _as_points("camera_positions", np.reshape(camera_positions, (-1, 3)))
    if len(idx) == 0:
        return None, counts, "no points in the part (empty selection)"

    g = config.gripper
    lo, hi = box_bounds(g, margin_m=config.collision_margin_m)
    r_lo, r_hi = closing_region(g)
    deltas = placement_offsets(config.num_placements, g.max_opening_m)
    t0 = config.init_bite_m - g.tcp_to_tip_m
    # The palm is big and sits behind the fingers: a coarser cloud is enough for it, with
    # the palm grown by half a coarse voxel's diagonal to stay (nearly) conservative.
    palm = np.array([n == "palm" for n in BOX_NAMES])
    grow_palm = np.sqrt(3.0) / 2.0 * max(config.palm_voxel_m, 0.0)
    lo[palm] -= grow_palm
    hi[palm] += grow_palm
    reach = hand_reach(lo, hi, float(np.abs(deltas).max()), t0, config.max_advance_m)

    part_pts = means[idx]
    pad = 0.0
    if log_scales is not None:
        pad = config.gaussian_extent_sigmas * float(np.exp(log_scales[idx].max()))
    grow = reach + pad
    box_min, box_max = part_pts.min(0) - grow, part_pts.max(0) + grow
    ws = np.flatnonzero(np.all((means >= box_min) & (means <= box_max), axis=1))
    pts = means[ws]
    is_part = np.zeros(n, dtype=bool)
    is_part[idx] = True
    is_part = is_part[ws]
    timings["workspace"] = time.perf_counter() - t

    t = time.perf_counter()
    up = np.asarray(config.up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    if normals is not None or quats is not None:
        # Per-Gaussian normals first, then averaged per voxel (after orienting, so that
        # opposite signs do not cancel).
        if normals is not None and normals_oriented:
            nrm = unit(normals[ws])
        elif normals is not None:
            nrm = orient_normals(pts, normals[ws], camera_positions, up)
        else:
            nrm = compute_normals(pts, quats[ws], log_scales[ws], camera_positions, up=up)
        pts, nrm, is_part = voxelise(pts, nrm, is_part, config.voxel_m)
    else:
        pts, _, is_part = voxelise(pts, None, is_part, config.voxel_m)
        nrm = compute_normals(
            pts, None, None, camera_positions, radius_m=config.frame_radius_m, up=up
        )
    palm_pts = voxelise(pts, None, is_part, config.palm_voxel_m)[0]
    timings["normals"] = time.perf_counter() - t
    if not is_part.any():
        return None, counts, "no points in the part after voxelising"

    t = time.perf_counter()
    part_local = np.flatnonzero(is_part)
    k = min(config.num_samples, len(part_local))
    samples = np.sort(rng.choice(part_local, size=k, replace=False))
    counts["sampled"] = k
    if frames_fn is None:
        M = normal_covariances(
            pts[part_local], nrm[part_local], pts[samples], config.frame_radius_m
        )
    else:
        M = frames_fn(pts[part_local], nrm[part_local], pts[samples], config.frame_radius_m)
    basis = canonical_frames(M, nrm[samples])
    phis = orientation_angles(config.num_orientations)
    R = hand_axes(basis, phis)
    if config.max_approach_angle_deg is None:
        allowed = np.ones((k, len(phis)), dtype=bool)
    else:
        cos_max = np.cos(np.deg2rad(config.max_approach_angle_deg))
        allowed = (R[..., 2] @ -up) >= cos_max
    counts["hands"] = k * len(phis) * len(deltas)
    counts["approach_ok"] = int(allowed.sum()) * len(deltas)
    timings["frames"] = time.perf_counter() - t
    problem = Problem(
        points=pts,
        normals=nrm,
        is_part=is_part,
        samples=samples,
        basis=basis,
        phis=phis,
        deltas=deltas,
        allowed=allowed,
        box_lo=lo,
        box_hi=hi,
        region_lo=r_lo,
        region_hi=r_hi,
        t0=t0,
        max_advance=config.max_advance_m,
        palm_points=palm_pts,
        box_tier=np.array([1 if n == "palm" else 0 for n in BOX_NAMES]),
        contact_tol=config.contact_tolerance_m,
    )
    if not allowed.any():
        return (
            problem,
            counts,
            f"no sampled frame allows an approach within {config.max_approach_angle_deg}° of down",
        )
    return problem, counts, None


@dataclass(frozen=True)
class _Swept:
    """Axis-aligned hand-frame bounds of every box of a tier over all placements and pushes."""

    lo: np.ndarray  # [3] (x, y, z) lower corner, hand axes relative to the sample
    hi: np.ndarray  # [3]


def _swept_bounds(pb: Problem, tier: int) -> _Swept | None:
    """The region a tier's boxes can reach (the fine tier also holds the closing region)."""
    sel = pb.box_tier == tier
    lo, hi = pb.box_lo[sel], pb.box_hi[sel]
    if tier == 0:
        lo = np.vstack([lo, pb.region_lo])
        hi = np.vstack([hi, pb.region_hi])
    if len(lo) == 0:
        return None
    d_lo, d_hi = float(pb.deltas.min()), float(pb.deltas.max())
    s_lo = np.array([lo[:, 0].min(), lo[:, 1].min() + d_lo, pb.t0 + lo[:, 2].min()])
    s_hi = np.array(
        [hi[:, 0].max(), hi[:, 1].max() + d_hi, pb.t0 + hi[:, 2].max() + pb.max_advance]
    )
    return _Swept(s_lo, s_hi)


@dataclass
class _Entries:
    """(hand pair, point) entries that may touch a box of one tier, in the hand's axes.

    A *pair* is one allowed (sample, orientation); pairs are numbered orientation-major and
    entries are stored grouped by pair (ascending), so the compiled loops of
    ``grasp.kernels`` read each pair's entries as one segment.
    """

    pair: np.ndarray  # [E] pair index, non-decreasing
    i: np.ndarray  # [E] point index into the tier's cloud
    vx: np.ndarray  # [E] hand-frame coordinates relative to the sample
    vy: np.ndarray  # [E]
    vz: np.ndarray  # [E]


def _tier_entries(
    pb: Problem,
    cloud: np.ndarray,  # [Mq, 3]
    swept: _Swept | None,
    pair_s: np.ndarray,  # [A] sample of each pair (orientation-major order)
    pair_o: np.ndarray,  # [A] orientation of each pair
) -> _Entries:
    empty = np.zeros(0)
    z = np.zeros(0, np.int64)
    if swept is None or len(pair_s) == 0 or len(cloud) == 0:
        return _Entries(z, z, empty, empty, empty)
    pair_id = np.full((len(pb.samples), len(pb.phis)), -1, np.int64)
    pair_id[pair_s, pair_o] = np.arange(len(pair_s))
    return _Entries(
        *tier_entries(
            np.ascontiguousarray(cloud, dtype=np.float64),
            np.ascontiguousarray(pb.points[pb.samples]),
            np.ascontiguousarray(pb.basis[:, 0]),
            np.ascontiguousarray(pb.basis[:, 1]),
            np.ascontiguousarray(pb.basis[:, 2]),
            pair_id,
            np.cos(pb.phis),
            np.sin(pb.phis),
            swept.lo,
            swept.hi,
            1e-9,  # the exact per-box tests decide; these culls only have to keep candidates
        )
    )


class FastHands:
    """Vectorised hand evaluation over all (allowed hand pair, nearby point) entries.

    Per tier (fine cloud: fingers + closing region; coarse cloud: palm) the points are culled
    once, per sample, to the slab and sphere the hand can sweep, then expressed in each
    allowed orientation's axes; the push then tests each entry against its tier's boxes at every
    placement in one compiled loop (``grasp.kernels.push_tier``).
    """

    def __init__(self, problem: Problem) -> None:
        pb = problem
        self.pb = pb
        o_idx, s_idx = np.nonzero(pb.allowed.T)  # orientation-major pair numbering
        self.pair_s, self.pair_o = s_idx, o_idx
        self.tiers = [
            _tier_entries(pb, cloud, _swept_bounds(pb, t), s_idx, o_idx)
            for t, cloud in enumerate((pb.points, pb.palm_points))
        ]

    def advance(self) -> np.ndarray:  # [S, O, P], NaN where the hand collides or is not asked
        pb = self.pb
        S, O, P = len(pb.samples), len(pb.phis), len(pb.deltas)
        A = len(self.pair_s)
        best = np.full((A, P), np.inf)
        hit = np.zeros((A, P), dtype=bool)
        for tier, en in enumerate(self.tiers):
            boxes = pb.box_tier == tier
            if not boxes.any() or len(en.pair) == 0:
                continue
            push_tier(
                pair_starts(en.pair, A),
                en.vx,
                en.vy,
                en.vz,
                np.ascontiguousarray(pb.box_lo[boxes]),
                np.ascontiguousarray(pb.box_hi[boxes]),
                pb.deltas,
                float(pb.t0),
                float(pb.max_advance),
                best,
                hit,
            )
        adv_pairs = np.minimum(best, pb.max_advance)
        adv_pairs[hit] = np.nan
        adv = np.full((S, O, P), np.nan)
        adv[self.pair_s, self.pair_o] = adv_pairs
        return adv

    def closing_stats(
        self,
        hands: np.ndarray,  # [H, 3] (sample, orientation, placement)
        adv: np.ndarray,  # [H]
    ) -> HandStats:
        pb = self.pb
        O, P = len(pb.phis), len(pb.deltas)
        H = len(hands)
        pair_of = np.full((len(pb.samples), O), -1, np.int64)
        pair_of[self.pair_s, self.pair_o] = np.arange(len(self.pair_s))
        hp = pair_of[hands[:, 0], hands[:, 1]]
        hid = np.full((len(self.pair_s), P), -1, np.int64)
        hid[hp, hands[:, 2]] = np.arange(H)
        hand_adv = np.full((len(self.pair_s), P), np.nan)
        hand_adv[hp, hands[:, 2]] = adv
        en = self.tiers[0]
        n_part = np.zeros(H, np.int64)
        n_all = np.zeros(H, np.int64)
        y_min, y_max = np.full(H, np.inf), np.full(H, -np.inf)
        c_sum, n_sum = np.zeros((2, H, 3)), np.zeros((2, H, 3))
        n_side, part_side = np.zeros((2, H)), np.zeros((2, H))
        # Each contact normal is flipped to face the hand's +y, so sign-ambiguous normals
        # (one-sided views, Gaussians) average instead of cancelling.
        closing_tier(
            en.pair,
            en.i,
            en.vx,
            en.vy,
            en.vz,
            hid,
            hand_adv,
            pb.deltas,
            float(pb.t0),
            pb.region_lo,
            pb.region_hi,
            pb.is_part.astype(np.float64),
            pb.points,
            pb.normals,
            self._y_world(hands),
            float(pb.contact_tol),
            n_part,
            n_all,
            y_min,
            y_max,
            c_sum,
            n_sum,
            n_side,
            part_side,
        )
        cnt = np.maximum(n_side, 1.0)
        c = c_sum / cnt[..., None]
        share = part_side / cnt
        return HandStats(
            n_part, n_all, y_min, y_max, c[0], c[1], n_sum[0], n_sum[1], share[0], share[1]
        )

    def _y_world(self, hands: np.ndarray) -> np.ndarray:  # [H, 3]
        b = self.pb.basis[hands[:, 0]]
        phi = self.pb.phis[hands[:, 1]][:, None]
        return np.sin(phi) * b[:, 1] - np.cos(phi) * b[:, 2]


def hand_poses(problem: Problem, hands: np.ndarray, adv: np.ndarray) -> np.ndarray:
    """``T_world_grasp`` [H, 4, 4] of hands (sample, orientation, placement) after the push."""
    pb = problem
    R = hand_axes(pb.basis[hands[:, 0]], pb.phis)[np.arange(len(hands)), hands[:, 1]]
    origin = (
        pb.points[pb.samples[hands[:, 0]]]
        + pb.deltas[hands[:, 2]][:, None] * R[:, :, 1]
        + (pb.t0 + adv)[:, None] * R[:, :, 2]
    )
    T = np.tile(np.eye(4), (len(hands), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = origin
    return T


def table_distances(
    T_world_grasp: np.ndarray,  # [H, 4, 4]
    table_plane: np.ndarray,  # [4] (n, d), n unit and pointing up: n·p + d = height
    config: GraspConfig,
) -> np.ndarray:  # [H] lowest signed height of any gripper box corner above the plane
    """Signed height of each hand's lowest box corner over the table plane."""
    corners = np.concatenate([box_corners(c, h) for c, h in gripper_boxes(config.gripper)])
    if len(T_world_grasp) == 0:
        return np.zeros(0)
    n = np.asarray(table_plane[:3], dtype=np.float64)
    # Height of corner c of hand h: n · (R_h c + t_h) + d = (R_hᵀ n) · c + n · t_h + d.
    n_hand = np.einsum("hji,j->hi", T_world_grasp[:, :3, :3], n)  # [H, 3]
    base = T_world_grasp[:, :3, 3] @ n + table_plane[3]  # [H]
    return (n_hand @ corners.T).min(1) + base


def hands_collide(
    problem: Problem,
    T_world_grasp: np.ndarray,  # [H, 4, 4]
) -> np.ndarray:  # [H] bool: some box holds a scene point
    """Collision of arbitrary hand poses with the problem's clouds (each gripper box against
    its tier's cloud, as in the push): for the few re-centred hands, not the search grid.
    All (hand, nearby point) pairs are tested at once; ``grasp.reference.hands_collide_loop``
    is the per-hand twin a test holds it against."""
    from scipy.spatial import cKDTree

    pb = problem
    H = len(T_world_grasp)
    out = np.zeros(H, dtype=bool)
    for tier, cloud in ((0, pb.points), (1, pb.palm_points)):
        boxes = np.flatnonzero(pb.box_tier == tier)
        if len(boxes) == 0 or len(cloud) == 0 or H == 0:
            continue
        tree = cKDTree(cloud)
        for b in boxes:
            # Candidates: the points within the box's half-diagonal of its centre.
            lo, hi = pb.box_lo[b], pb.box_hi[b]
            c_box = T_world_grasp[:, :3, :3] @ ((lo + hi) / 2) + T_world_grasp[:, :3, 3]
            near = tree.query_ball_point(c_box, float(np.linalg.norm(hi - lo)) / 2)
            lens = np.fromiter(map(len, near), dtype=np.int64, count=H)
            if lens.sum() == 0:
                continue
            h = np.repeat(np.arange(H), lens)
            i = np.concatenate([np.asarray(n, dtype=np.int64) for n in near if n])
            d = cloud[i] - T_world_grasp[h, :3, 3]
            p = np.einsum("ek,ekj->ej", d, T_world_grasp[h, :3, :3])  # hand-frame coordinates
            inside = np.all((p > lo) & (p < hi), axis=1)
            out |= np.bincount(h, weights=inside, minlength=H) > 0
    return out


def _inside_workspace(T: np.ndarray, config: GraspConfig) -> np.ndarray:  # [H,4,4] -> [H]
    """Hand centres inside ``config``'s workspace box (all True without one)."""
    if config.workspace_min_m is None:
        return np.ones(len(T), dtype=bool)
    c = T[:, :3, 3]
    return np.all((c >= config.workspace_min_m) & (c <= config.workspace_max_m), axis=1)


def _recentre(
    problem: Problem,
    T: np.ndarray,  # [K, 4, 4] chosen hands
    y_mid: np.ndarray,  # [K] centre of what lies between the pads, hand y [m]
    table_plane: np.ndarray | None,
    config: GraspConfig,
) -> np.ndarray:  # [K, 4, 4]
    """Each hand moved along its closing axis onto ``y_mid`` where that is collision-free."""
    moved = T.copy()
    moved[:, :3, 3] += y_mid[:, None] * T[:, :3, 1]
    ok = ~hands_collide(problem, moved) & _inside_workspace(moved, config)
    if table_plane is not None:
        ok &= table_distances(moved, table_plane, config) >= config.table_clearance_m
    return np.where(ok[:, None, None], moved, T)


def _nms(T: np.ndarray, order: np.ndarray, config: GraspConfig) -> list[int]:
    """Greedy suppression of grasps near an already kept, better one (180° about z alike)."""
    cos_max = np.cos(np.deg2rad(config.nms_angle_deg))
    keep: list[int] = []
    alive = order.copy()
    flip = np.diag([-1.0, -1.0, 1.0])
    while len(alive) and len(keep) < config.max_grasps:
        i = alive[0]
        keep.append(int(i))
        rest = alive[1:]
        near = np.linalg.norm(T[rest, :3, 3] - T[i, :3, 3], axis=1) < config.nms_distance_m
        Ri = T[i, :3, :3]
        tr = np.einsum("ij,hij->h", Ri, T[rest, :3, :3])
        tr_f = np.einsum("ij,hij->h", Ri @ flip, T[rest, :3, :3])
        cos_angle = (np.maximum(tr, tr_f) - 1.0) / 2.0
        alive = rest[~(near & (cos_angle > cos_max))]
    return keep


@dataclass(frozen=True)
class _Filter:
    """One closing-region setting: what each hand has (``have [H]``) against it."""

    setting: str  # "GraspConfig.min_points"
    current: float
    have: np.ndarray  # [H]
    at_least: bool  # a hand passes when have >= value (else have <= limit(value))
    limit: Callable[[float], float] | None = None  # value -> the bound on ``have`` (the room)
    step: float = 0.01  # the suggested value's rounding
    words: str = ""  # what passing means, with "{v}" for the setting's value

    def bound(self, value: float) -> float:
        return value if self.limit is None else self.limit(value)

    def passes(self, value: float) -> np.ndarray:  # -> [H] bool
        b = self.bound(value)
        return self.have >= b if self.at_least else self.have <= b

    def relaxed(self, among: np.ndarray, k: int = 10) -> float:
        """The setting's value at which the ``k`` best of ``among`` [H] bool pass."""
        have = np.sort(self.have[among])
        if self.at_least:
            best = float(have[::-1][min(k, len(have)) - 1])
            if self.setting == "GraspConfig.min_points":
                return float(max(1, int(best)))
            return max(0.0, round_down(best, self.step))
        need = float(have[min(k, len(have)) - 1])  # the k-th least width: room = opening - 2v
        return max(0.0, round_down((self.limit(0.0) - need) / 2.0, self.step))


def _closing_filters(st: HandStats, purity: np.ndarray, config: GraspConfig) -> list[_Filter]:
    """The settings a hand's closing region must meet (those in use)."""
    out = [
        _Filter(
            "GraspConfig.min_points",
            config.min_points,
            st.n_part,
            True,
            words="hold {v:g} part points between the pads",
        ),
        _Filter(
            "GraspConfig.min_part_fraction",
            config.min_part_fraction,
            purity,
            True,
            words="have the part as at least {v:.0%} of what is between the pads",
        ),
    ]
    if config.min_contact_part_fraction > 0:
        out.append(
            _Filter(
                "GraspConfig.min_contact_part_fraction",
                config.min_contact_part_fraction,
                np.minimum(st.part_left, st.part_right),
                True,
                words="meet the part first with both pads ({v:.0%} of each pad's contacts)",
            )
        )
    if config.open_clearance_m > 0:
        opening = config.gripper.max_opening_m
        out.append(
            _Filter(
                "GraspConfig.open_clearance_m",
                config.open_clearance_m,
                st.y_max - st.y_min,
                False,
                limit=lambda v: opening - 2.0 * v,
                step=0.0005,
                words="leave {mm} free beside what they hold at the full opening of "
                f"{opening * 1000:g} mm",
            )
        )
    return out


def _closing_region_why(
    filters: list[_Filter],
    n_hands: int,
    ok: np.ndarray | None,  # [H] bool: hands the later stages keep (the friction cone), or None
) -> tuple[str, list[Try]]:
    """Why no hand meets every closing-region setting: how many meet each, and for each
    setting the value that lets hands meeting all the others (and the cone) past."""
    said, tries = [], []
    for f in filters:
        n = int(f.passes(f.current).sum())
        if f.setting == "GraspConfig.min_part_fraction" and f.current <= 0:
            continue
        v = f.current
        said.append(f"{n} " + f.words.format(v=v, mm=f"{v * 1000:g} mm") + f" ({f.setting})")
        others = np.logical_and.reduce([g.passes(g.current) for g in filters if g is not f])
        for among in ([others & ok] if ok is not None else []) + [others]:
            if among.any():
                value = f.relaxed(among)
                passes = int((others & f.passes(value)).sum())
                if value != f.current and passes:
                    tries.append(Try("closing region", f.setting, value, passes))
                break
    tries.sort(key=lambda t: -t.passes)
    where = f"the {n_hands} collision-free hands above the table"
    if len(said) == 1:
        return f"none of {where} " + said[0].split(" ", 1)[1], tries
    return f"of {where}, " + ", ".join(said) + ", but none does all", tries


def evaluate(
    problem: Problem,
    counts: dict[str, int],
    timings: dict[str, float],
    config: GraspConfig,
    evaluator_cls,
    table_plane: np.ndarray | None,
) -> tuple[GraspResult, list[Try]]:
    """The shared back half: push + collision, filters, closing region, antipodal, rank.
    When it returns no grasp, also the settings to try (``grasp.explain``)."""
    pb = problem
    t = time.perf_counter()
    ev = evaluator_cls(pb)
    adv = ev.advance()
    hands = np.argwhere(np.isfinite(adv))
    hadv = adv[hands[:, 0], hands[:, 1], hands[:, 2]]
    counts["collision_free"] = len(hands)
    timings["collision"] = time.perf_counter() - t
    if len(hands) == 0:
        tries = []
        why = (
            f"every one of the {counts['approach_ok']} hands tried collides with the scene "
            "before it reaches the part"
        )
        wide = too_wide(pb.points[pb.is_part], config, "collision")
        if wide is not None:
            why = f"{wide[0]}; {why}"
            tries.append(wide[1])
        if config.collision_margin_m > 0:  # half the margin, else none (checked in turn)
            why += (
                f" (with a margin of {config.collision_margin_m * 1000:g} mm round the hand, "
                "GraspConfig.collision_margin_m)"
            )
            half = round_down(config.collision_margin_m / 2.0, 0.0005)
            for v in dict.fromkeys((half, 0.0)):
                tries.append(Try("collision", "GraspConfig.collision_margin_m", v, 0))
        return GraspResult([], why, timings, counts, stage="collision"), tries

    t = time.perf_counter()
    T = hand_poses(pb, hands, hadv)
    keep = np.ones(len(hands), dtype=bool)
    if table_plane is not None:
        # The table stops the push like any obstacle: a hand that went below it backs off
        # along its approach until its lowest corner clears it (every pose between the start
        # and the push's end is collision-free); one that would have to back past its start
        # is dropped.
        n = np.asarray(table_plane[:3], dtype=np.float64)
        lack = config.table_clearance_m - table_distances(T, table_plane, config)
        down = -(T[:, :3, 2] @ n) / np.linalg.norm(n)  # > 0: the approach descends
        low = lack > 0
        back = np.where(low, lack / np.maximum(down, 1e-9), 0.0)
        keep &= ~low | ((down > 1e-3) & (back <= hadv))
        hadv = hadv - back
        T[:, :3, 3] -= back[:, None] * T[:, :3, 2]  # = hand_poses(pb, hands, hadv)
    above = int(keep.sum())
    inside = _inside_workspace(T, config)
    keep &= inside
    hands, hadv, T = hands[keep], hadv[keep], T[keep]
    counts["above_table"] = len(hands)
    if len(hands) == 0:
        n_free = counts["collision_free"]
        parts = []
        if above < n_free:
            parts.append(
                f"{n_free - above} would go below the table (clearance "
                f"{config.table_clearance_m * 1000:g} mm, GraspConfig.table_clearance_m)"
            )
        if int(inside.sum()) < n_free:
            parts.append(
                f"{n_free - int(inside.sum())} leave the workspace box "
                "(GraspConfig.workspace_min_m .. workspace_max_m)"
            )
        tries = []
        if above == 0 and config.table_clearance_m > 0:
            tries.append(Try("table", "GraspConfig.table_clearance_m", 0.0, 0))
        return (
            GraspResult(
                [],
                f"every one of the {n_free} collision-free hands is dropped: "
                + " and ".join(parts),
                timings,
                counts,
                stage="table" if above == 0 else "workspace",
            ),
            tries,
        )

    st = ev.closing_stats(hands, hadv)
    empty = st.n_all == 0
    st.y_min[empty], st.y_max[empty] = 0.0, 0.0
    timings["closing_region"] = time.perf_counter() - t

    t = time.perf_counter()
    purity = st.n_part / np.maximum(st.n_all, 1)
    filters = _closing_filters(st, purity, config)
    enough = np.logical_and.reduce([f.passes(f.current) for f in filters])
    counts["enough_points"] = int(enough.sum())
    yw = T[:, :3, 1]
    d = st.c_left - st.c_right
    short = np.linalg.norm(d, axis=1) < 1e-6
    d[short] = yw[short]
    d = unit(d)
    cos_l = np.abs(np.einsum("hk,hk->h", unit(st.n_left), d))
    cos_r = np.abs(np.einsum("hk,hk->h", unit(st.n_right), d))
    cos_f = np.cos(np.deg2rad(config.friction_deg))
    worst = np.minimum(cos_l, cos_r)
    antipodal = enough & (worst >= cos_f)
    counts["antipodal"] = int(antipodal.sum())
    if not enough.any():
        timings["score"] = time.perf_counter() - t
        ok = None if config.non_antipodal_fallback else worst >= cos_f
        why, tries = _closing_region_why(filters, len(hands), ok)
        wide = too_wide(pb.points[pb.is_part], config, "closing region")
        if wide is not None:
            why = f"{wide[0]}; {why}"
            tries.insert(0, wide[1])
        return GraspResult([], why, timings, counts, stage="closing region"), tries
    fallback = not antipodal.any()
    if fallback and not config.non_antipodal_fallback:
        timings["score"] = time.perf_counter() - t
        off_deg = float(np.degrees(np.arccos(np.clip(worst[enough].max(), -1.0, 1.0))))
        why = (
            f"no grasp is antipodal within the {config.friction_deg}° friction cone "
            f"(GraspConfig.friction_deg): of the {int(enough.sum())} hands that hold the part, "
            f"the best has a contact normal {off_deg:.1f}° off the line between the contacts"
        )
        tries = []
        wide = too_wide(pb.points[pb.is_part], config, "antipodal")
        if wide is not None:
            why = f"{wide[0]}, so the hands that fit close across an edge or a corner; {why}"
            tries.append(wide[1])
        v = round_up(off_deg, 1.0)
        if v < 90.0:
            inside = int((worst[enough] >= np.cos(np.deg2rad(v))).sum())
            tries.append(Try("antipodal", "GraspConfig.friction_deg", v, inside))
        return GraspResult([], why, timings, counts, stage="antipodal"), tries
    g = config.gripper
    # Inside the cone: how far inside. Outside it (the fallback's hands): how well aligned
    # the contact normals are, the cosine itself.
    s_anti = np.where(
        antipodal,
        np.clip((worst - cos_f) / (1.0 - cos_f), 0.0, 1.0),
        np.clip(worst, 0.0, 1.0),
    )
    s_sup = np.minimum(1.0, st.n_part / (4.0 * config.min_points))
    y_mid = (st.y_max + st.y_min) / 2.0
    s_cy = 1.0 - np.clip(np.abs(y_mid) / (g.max_opening_m / 2.0), 0.0, 1.0)
    zc = np.einsum("hk,hk->h", (st.c_left + st.c_right) / 2.0 - T[:, :3, 3], T[:, :3, 2])
    pad_mid = g.tcp_to_tip_m - g.pad_height_m / 2.0
    s_cz = 1.0 - np.clip(np.abs(zc - pad_mid) / (g.pad_height_m / 2.0), 0.0, 1.0)
    down = -np.asarray(config.up, dtype=np.float64) / np.linalg.norm(config.up)
    s_vert = np.clip(T[:, :3, 2] @ down, 0.0, 1.0)
    w = np.array(config.score_weights())
    parts = np.stack([s_anti, s_sup, (s_cy + s_cz) / 2.0, s_vert, purity], axis=1)
    score = parts @ w / max(w.sum(), 1e-12)

    def ranked(cand: np.ndarray) -> np.ndarray:
        # Stable sort on a rounded score: equal scores keep hand order, so both
        # implementations (whose sums may differ in the last bits) rank alike.
        return cand[np.argsort(-np.round(score[cand], 12), kind="stable")]

    order = ranked(np.flatnonzero(antipodal))
    if config.non_antipodal_fallback:
        # The hands outside the cone follow every antipodal one: where the few antipodal
        # hands are out of the arm's reach (a pan's rim), the executor still has the rest.
        order = np.concatenate([order, ranked(np.flatnonzero(enough & ~antipodal))])
    kept = _nms(T, order, config)
    width = np.minimum(st.y_max - st.y_min, g.max_opening_m)
    T_out = T.copy()
    if config.recentre and kept:
        T_out[kept] = _recentre(pb, T[kept], y_mid[kept], table_plane, config)
    weights = dict(zip(SCORE_TERMS, (float(v) for v in w), strict=True))
    contact_deg = np.degrees(np.arccos(np.clip(worst, -1.0, 1.0)))
    approach_deg = np.degrees(np.arccos(np.clip(T[:, :3, 2] @ down, -1.0, 1.0)))
    pads_on_part = np.minimum(st.part_left, st.part_right)
    grasps = [
        Grasp(
            T_world_grasp=T_out[i],
            width_m=float(width[i]),
            score=float(score[i]),
            contacts=np.stack([st.c_left[i], st.c_right[i]]),
            antipodal=bool(antipodal[i]),
            n_part_points=int(st.n_part[i]),
            terms=dict(zip(SCORE_TERMS, (float(v) for v in parts[i]), strict=True)),
            weights=weights,
            geometry={
                "contact_deg": float(contact_deg[i]),
                "approach_deg": float(approach_deg[i]),
                "width_margin_m": float(g.max_opening_m - width[i]),
                "pads_on_part": float(pads_on_part[i]),
            },
        )
        for i in kept
    ]
    counts["returned"] = len(grasps)
    timings["score"] = time.perf_counter() - t
    return GraspResult(grasps, None, timings, counts), []


def propose_grasps(
    means: np.ndarray,  # [N, 3] all scene Gaussians (world), used for collision
    part_mask: np.ndarray,  # [N] bool, or indices of the asked part's Gaussians
    *,
    normals: np.ndarray | None = None,  # [N, 3]; None -> computed
    normals_oriented: bool = False,  # True: ``normals`` already face outwards, keep their signs
    quats: np.ndarray | None = None,  # [N, 4] wxyz: normals from each Gaussian's shortest axis
    log_scales: np.ndarray | None = None,  # [N, 3]: also pads the workspace
    camera_positions: np.ndarray | None = None,  # [C, 3] orient normals towards them
    table_plane: np.ndarray | None = None,  # [4] (n, d), n up: no box may go below n·p + d = 0
    config: GraspConfig = GraspConfig(),
    rng: np.random.Generator | None = None,
    _evaluator=FastHands,
    _frames_fn=None,
    _explain: bool = True,  # False: no reruns to check what an empty result suggests
) -> GraspResult:
    """Antipodal parallel-jaw grasps on a part; never raises on empty input or results.

    Returns grasps sorted by score (best first); an empty list comes with ``reason``, the
    ``stage`` that dropped every hand and, when one setting changes that, its
    ``suggestion`` (checked by proposing again with it: ``grasp.explain``).
    ``timings`` holds seconds per stage (and ``total``), ``counts`` the survivors per stage
    (``grasp.types.STAGES``). Bad input (shapes, NaN) raises ``ValueError`` naming it.
    """
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    rng = np.random.default_rng(config.seed) if rng is None else rng
    if table_plane is not None:
        table_plane = np.asarray(table_plane, dtype=np.float64).reshape(-1)
        if table_plane.shape != (4,) or not np.all(np.isfinite(table_plane)):
            raise ValueError("table_plane must be 4 finite numbers (a, b, c, d)")
        table_plane = table_plane / np.linalg.norm(table_plane[:3])
    problem, counts, reason = prepare(
        means,
        part_mask,
        normals=normals,
        quats=quats,
        log_scales=log_scales,
        camera_positions=camera_positions,
        config=config,
        normals_oriented=normals_oriented,
        rng=rng,
        timings=timings,
        frames_fn=_frames_fn,
    )
    tries: list[Try] = []
    if reason is None:
        result, tries = evaluate(problem, counts, timings, config, _evaluator, table_plane)
    elif problem is None:
        result = GraspResult([], reason, timings, counts, stage="part")
    else:  # no sampled frame allows an approach near enough to 'down'
        up = np.asarray(config.up, dtype=np.float64)
        cos = hand_axes(problem.basis, problem.phis)[..., 2] @ (-up / np.linalg.norm(up))
        deg = np.sort(np.degrees(np.arccos(np.clip(cos.ravel(), -1.0, 1.0))))  # [S*O]
        reason += f" (GraspConfig.max_approach_angle_deg); the steepest is {deg[0]:.1f}°"
        v = min(180.0, round_up(float(deg[min(10, len(deg)) - 1]), 1.0))  # lets 10 in
        tries = [Try("approach", "GraspConfig.max_approach_angle_deg", v, 0)]
        result = GraspResult([], reason, timings, counts, stage="approach")
    for k in STAGES:
        counts.setdefault(k, 0)
    if tries and _explain:
        t = time.perf_counter()
        tip, words = checked(
            tries,
            config,
            lambda cfg: propose_grasps(
                means,
                part_mask,
                normals=normals,
                normals_oriented=normals_oriented,
                quats=quats,
                log_scales=log_scales,
                camera_positions=camera_positions,
                table_plane=table_plane,
                config=cfg,
                _evaluator=_evaluator,
                _frames_fn=_frames_fn,
                _explain=False,
            ),
        )
        result = replace(result, reason=result.reason + words, suggestion=tip)
        timings["explain"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    return result


@functools.cache
def warm_up() -> GraspResult:
    """Compile (the first time: about 3.5 s on the 2-core CPU) or load from numba's cache
    (about 0.2 s) the sampler's kernels (``grasp.kernels``), through one small proposal on a
    synthetic mug, so that an operator's first grasp does not pay for it. Returns that
    proposal; once per process (the engine calls it after every build and load)."""
    from grasp.synthetic import synthetic_mug

    mug = synthetic_mug(300, seed=0)
    return propose_grasps(
        mug.points,
        mug.labels > 0,
        normals=mug.normals,
        config=GraspConfig(num_samples=8, max_approach_angle_deg=None),
    )
