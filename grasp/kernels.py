"""Compiled (numba) inner loops of the grasp sampler's hand search (``grasp.sampler.FastHands``).

``tier_entries`` culls each tier's cloud to the (hand pair, point) entries a hand can reach;
``push_tier`` and ``closing_tier`` then do one small test per (entry, gripper box,
placement), which numpy could only do through [entries, placements] temporaries per box
(most of the push's time). Here each entry is read once and its boxes and placements are
looped in registers. Same comparisons as ``grasp.reference.LoopHands``, which the tests hold
the sampler to.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def push_tier(
    starts,  # [A + 1] int64: entries of pair a are starts[a]:starts[a + 1]
    vx,  # [E] float64 hand-frame coordinates of the entries (relative to the sample)
    vy,  # [E]
    vz,  # [E]
    box_lo,  # [B, 3] float64 boxes of this tier (hand frame, before the push)
    box_hi,  # [B, 3]
    deltas,  # [P] float64 placement offsets along the closing axis
    t0,  # float: the hands' start along the approach axis
    max_advance,  # float
    best,  # [A, P] float64 in/out: least free push so far (+inf: nothing in the way)
    hit,  # [A, P] bool in/out: some point lies inside a box before the push
):
    n_pairs = starts.shape[0] - 1
    n_boxes = box_lo.shape[0]
    n_place = deltas.shape[0]
    for a in range(n_pairs):
        for e in range(starts[a], starts[a + 1]):
            x, y, z = vx[e], vy[e], vz[e]
            for b in range(n_boxes):
                if x < box_lo[b, 0] or x > box_hi[b, 0]:
                    continue
                z_top = t0 + box_hi[b, 2]
                if z < t0 + box_lo[b, 2] or z > z_top + max_advance:
                    continue  # behind the box, or beyond the longest push
                gap = z - z_top
                for j in range(n_place):
                    rel = y - deltas[j]
                    if rel < box_lo[b, 1] or rel > box_hi[b, 1]:
                        continue
                    if z <= z_top:
                        hit[a, j] = True
                    if gap < best[a, j]:
                        best[a, j] = gap


def pair_starts(pair: np.ndarray, n_pairs: int) -> np.ndarray:  # [E] sorted -> [A + 1]
    """Segment bounds of entries grouped by a non-decreasing pair index."""
    return np.searchsorted(pair, np.arange(n_pairs + 1)).astype(np.int64)


@njit(cache=True)
def closing_tier(
    pair,  # [E] int64 entries' hand pair (fine tier)
    point,  # [E] int64 entries' point index into the fine cloud
    vx,  # [E] float64 hand-frame coordinates (relative to the sample)
    vy,  # [E]
    vz,  # [E]
    hand_id,  # [A, P] int64 hand of each (pair, placement), -1 where none is asked
    hand_adv,  # [A, P] float64 each asked hand's push
    deltas,  # [P]
    t0,  # float
    region_lo,  # [3] closing region (hand frame, after the push)
    region_hi,  # [3]
    is_part,  # [M] float64 1.0 for the part's points
    points,  # [M, 3] world
    normals,  # [M, 3]
    y_world,  # [H, 3] each hand's closing axis (world)
    contact_tol,  # float
    n_part,  # [H] int64 out (zeros)
    n_all,  # [H] int64 out (zeros)
    y_min,  # [H] out (+inf)
    y_max,  # [H] out (-inf)
    c_sum,  # [2, H, 3] out (zeros): sums of contact positions, +y side then -y side
    n_sum,  # [2, H, 3] out (zeros): sums of contact normals, flipped to face +y
    n_side,  # [2, H] out (zeros): contact points per side
    part_side,  # [2, H] out (zeros): part contact points per side
):
    """Closing-region statistics of the asked hands: what lies between the pads, its
    extent along the closing axis, and the points within ``contact_tol`` of each extreme
    (the pads' first contacts). Two passes: the extremes first, then the contacts."""
    n_place = deltas.shape[0]
    z_lo = t0 + region_lo[2]
    for sweep in range(2):
        for e in range(pair.shape[0]):
            x, z = vx[e], vz[e]
            if x < region_lo[0] or x > region_hi[0] or z < z_lo:
                continue
            a = pair[e]
            for j in range(n_place):
                h = hand_id[a, j]
                if h < 0:
                    continue
                rel = vy[e] - deltas[j]
                zrel = z - t0 - hand_adv[a, j]
                if not (region_lo[1] < rel < region_hi[1]) or zrel < region_lo[2]:
                    continue
                if zrel > region_hi[2]:
                    continue
                q = point[e]
                if sweep == 0:
                    n_all[h] += 1
                    if is_part[q] > 0.5:
                        n_part[h] += 1
                    y_min[h] = min(y_min[h], rel)
                    y_max[h] = max(y_max[h], rel)
                    continue
                s = normals[q, 0] * y_world[h, 0] + normals[q, 1] * y_world[h, 1]
                s += normals[q, 2] * y_world[h, 2]
                sign = -1.0 if s < 0 else 1.0
                for side in range(2):
                    if side == 0 and rel < y_max[h] - contact_tol:
                        continue
                    if side == 1 and rel > y_min[h] + contact_tol:
                        continue
                    n_side[side, h] += 1.0
                    part_side[side, h] += is_part[q]
                    for k in range(3):
                        c_sum[side, h, k] += points[q, k]
                        n_sum[side, h, k] += sign * normals[q, k]


@njit(cache=True)
def tier_entries(
    cloud,  # [M, 3] float64 the tier's points (world)
    centres,  # [S, 3] the samples' positions
    axis_a,  # [S, 3] each sample's curvature axis (hand x)
    axis_e1,  # [S, 3] the two axes the orientations turn in
    axis_e2,  # [S, 3]
    pair_id,  # [S, O] int64 pair of (sample, orientation), -1 where not asked; ascending
    #           in (orientation, sample) order
    cos_phi,  # [O]
    sin_phi,  # [O]
    lo,  # [3] swept bounds of the tier's boxes (hand frame, relative to the sample)
    hi,  # [3]
    tol,  # float: the culls only keep candidates; the exact tests come later
):
    """(pair, point) entries that may touch a box of the tier, grouped by ascending pair and
    by point within a pair, in each pair's hand axes (x, y, z)."""
    S, O = pair_id.shape
    M = cloud.shape[0]
    r2 = 0.0
    for k in range(3):
        r2 += max(lo[k] * lo[k], hi[k] * hi[k])
    # Per sample, the points in its slab |x| and in the sphere holding every orientation's
    # swept box: the orientation loop below only turns these. The cull is written out in
    # both the counting and the filling pass: with one inlined helper returning a tuple
    # instead, the sampler's collision stage took 48 ms, not 17 ms, on a pan handle.
    cnt = np.zeros(S + 1, np.int64)
    for s in range(S):
        if pair_id[s].max() < 0:
            continue
        for q in range(M):
            d0 = cloud[q, 0] - centres[s, 0]
            d1 = cloud[q, 1] - centres[s, 1]
            d2 = cloud[q, 2] - centres[s, 2]
            x = d0 * axis_a[s, 0] + d1 * axis_a[s, 1] + d2 * axis_a[s, 2]
            if x < lo[0] - tol or x > hi[0] + tol:
                continue
            u1 = d0 * axis_e1[s, 0] + d1 * axis_e1[s, 1] + d2 * axis_e1[s, 2]
            u2 = d0 * axis_e2[s, 0] + d1 * axis_e2[s, 1] + d2 * axis_e2[s, 2]
            if u1 * u1 + u2 * u2 <= r2 - x * x + tol:
                cnt[s + 1] += 1
    for s in range(S):
        cnt[s + 1] += cnt[s]
    cq = np.empty(cnt[S], np.int64)
    cx = np.empty(cnt[S])
    cu1 = np.empty(cnt[S])
    cu2 = np.empty(cnt[S])
    fill = cnt[:-1].copy()
    for s in range(S):
        if pair_id[s].max() < 0:
            continue
        for q in range(M):
            d0 = cloud[q, 0] - centres[s, 0]
            d1 = cloud[q, 1] - centres[s, 1]
            d2 = cloud[q, 2] - centres[s, 2]
            x = d0 * axis_a[s, 0] + d1 * axis_a[s, 1] + d2 * axis_a[s, 2]
            if x < lo[0] - tol or x > hi[0] + tol:
                continue
            u1 = d0 * axis_e1[s, 0] + d1 * axis_e1[s, 1] + d2 * axis_e1[s, 2]
            u2 = d0 * axis_e2[s, 0] + d1 * axis_e2[s, 1] + d2 * axis_e2[s, 2]
            if u1 * u1 + u2 * u2 <= r2 - x * x + tol:
                f = fill[s]
                cq[f], cx[f], cu1[f], cu2[f] = q, x, u1, u2
                fill[s] = f + 1
    bound = 0
    for o in range(O):
        for s in range(S):
            if pair_id[s, o] >= 0:
                bound += cnt[s + 1] - cnt[s]
    out_pair = np.empty(bound, np.int64)
    out_i = np.empty(bound, np.int64)
    out_x = np.empty(bound)
    out_y = np.empty(bound)
    out_z = np.empty(bound)
    n = 0
    for o in range(O):
        c, sn = cos_phi[o], sin_phi[o]
        for s in range(S):
            p = pair_id[s, o]
            if p < 0:
                continue
            for f in range(cnt[s], cnt[s + 1]):
                vz = c * cu1[f] + sn * cu2[f]
                vy = sn * cu1[f] - c * cu2[f]
                if vy < lo[1] - tol or vy > hi[1] + tol or vz < lo[2] - tol or vz > hi[2] + tol:
                    continue
                out_pair[n], out_i[n], out_x[n], out_y[n], out_z[n] = p, cq[f], cx[f], vy, vz
                n += 1
    return out_pair[:n], out_i[:n], out_x[:n], out_y[:n], out_z[:n]
