"""The slow, obvious reference of the grasp sampler: Python loops over samples and hands.

Same math as ``grasp.sampler.FastHands`` (and the same shared stages), written hand by hand
against every workspace point, with no neighbour pruning; a test holds the fast one to it.
"""

from __future__ import annotations

import numpy as np

from grasp.config import GraspConfig
from grasp.sampler import HandStats, Problem, propose_grasps
from grasp.types import GraspResult


def normal_covariances_loop(
    points: np.ndarray,  # [M, 3]
    normals: np.ndarray,  # [M, 3]
    centres: np.ndarray,  # [S, 3]
    radius_m: float,
) -> np.ndarray:  # [S, 3, 3]
    """``Σ n nᵀ`` over the points within ``radius_m``, one centre and one point at a time."""
    M = np.zeros((len(centres), 3, 3))
    for s, c in enumerate(centres):
        for p, n in zip(points, normals):
            if np.linalg.norm(p - c) <= radius_m:
                M[s] += np.outer(n, n)
    return M


class LoopHands:
    """Hand evaluation by loops: for each hand, every workspace point in its frame."""

    def __init__(self, problem: Problem) -> None:
        self.pb = problem

    def _frame(self, s: int, o: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a, e1, e2 = self.pb.basis[s]
        phi = self.pb.phis[o]
        z = np.cos(phi) * e1 + np.sin(phi) * e2
        y = np.sin(phi) * e1 - np.cos(phi) * e2
        return a, y, z

    def _coords(self, s: int, o: int, cloud=None) -> np.ndarray:  # [M, 3] in the hand's axes
        pb = self.pb
        a, y, z = self._frame(s, o)
        d = (pb.points if cloud is None else cloud) - pb.points[pb.samples[s]]
        return np.stack([d @ a, d @ y, d @ z], axis=1)

    def advance(self) -> np.ndarray:  # [S, O, P]
        pb = self.pb
        S, O, P = len(pb.samples), len(pb.phis), len(pb.deltas)
        adv = np.full((S, O, P), np.nan)
        for s in range(S):
            for o in range(O):
                if not pb.allowed[s, o]:
                    continue
                v = [self._coords(s, o), self._coords(s, o, pb.palm_points)]
                for j, delta in enumerate(pb.deltas):
                    best, hit = pb.max_advance, False
                    for lo, hi, tier in zip(pb.box_lo, pb.box_hi, pb.box_tier):
                        for x, y, z in v[tier]:
                            in_section = lo[0] <= x <= hi[0] and lo[1] <= y - delta <= hi[1]
                            if not in_section or z < pb.t0 + lo[2]:
                                continue  # beside the box, or behind it: never touched
                            if z <= pb.t0 + hi[2]:
                                hit = True  # inside the box before the push
                            best = min(best, z - (pb.t0 + hi[2]))
                    if not hit:
                        adv[s, o, j] = best
        return adv

    def closing_stats(self, hands: np.ndarray, adv: np.ndarray) -> HandStats:
        pb = self.pb
        H = len(hands)
        out = {k: np.zeros((H, 3)) for k in ("c_left", "c_right", "n_left", "n_right")}
        share = {"left": np.zeros(H), "right": np.zeros(H)}
        n_part = np.zeros(H, dtype=np.int64)
        n_all = np.zeros(H, dtype=np.int64)
        y_min, y_max = np.full(H, np.inf), np.full(H, -np.inf)
        lo, hi = pb.region_lo, pb.region_hi
        for h, (s, o, j) in enumerate(hands):
            v = self._coords(s, o)
            _, yw, _ = self._frame(s, o)
            inside = []
            for i, (x, y, z) in enumerate(v):
                y, z = y - pb.deltas[j], z - pb.t0 - adv[h]
                if lo[0] <= x <= hi[0] and lo[1] < y < hi[1] and lo[2] <= z <= hi[2]:
                    inside.append((i, y))
            for i, y in inside:
                n_part[h] += int(pb.is_part[i])
                n_all[h] += 1
                y_min[h], y_max[h] = min(y_min[h], y), max(y_max[h], y)
            for side, test in (
                ("left", lambda y, h=h: y >= y_max[h] - pb.contact_tol),
                ("right", lambda y, h=h: y <= y_min[h] + pb.contact_tol),
            ):
                pts = [pb.points[i] for i, y in inside if test(y)]
                nrm = [
                    pb.normals[i] * (1.0 if pb.normals[i] @ yw >= 0 else -1.0)
                    for i, y in inside
                    if test(y)
                ]
                on_part = [float(pb.is_part[i]) for i, y in inside if test(y)]
                if pts:
                    out[f"c_{side}"][h] = np.mean(pts, axis=0)
                    out[f"n_{side}"][h] = np.sum(nrm, axis=0)
                    share[side][h] = np.mean(on_part)
        return HandStats(
            n_part,
            n_all,
            y_min,
            y_max,
            out["c_left"],
            out["c_right"],
            out["n_left"],
            out["n_right"],
            share["left"],
            share["right"],
        )


def propose_grasps_reference(
    means: np.ndarray,  # [N, 3]
    part_mask: np.ndarray,  # [N] bool or indices
    *,
    config: GraspConfig = GraspConfig(),
    **kwargs,
) -> GraspResult:
    """``propose_grasps`` with the loop implementation of frames, push and closing region."""
    return propose_grasps(
        means,
        part_mask,
        config=config,
        _evaluator=LoopHands,
        _frames_fn=normal_covariances_loop,
        **kwargs,
    )


def hands_collide_loop(problem, T_world_grasp: np.ndarray) -> np.ndarray:  # [H, 4, 4] -> [H]
    """``grasp.sampler.hands_collide`` one hand and one point at a time."""
    pb = problem
    out = np.zeros(len(T_world_grasp), dtype=bool)
    for h, T in enumerate(T_world_grasp):
        for tier, cloud in ((0, pb.points), (1, pb.palm_points)):
            for b in np.flatnonzero(pb.box_tier == tier):
                lo, hi = pb.box_lo[b], pb.box_hi[b]
                for q in cloud:
                    p = (q - T[:3, 3]) @ T[:3, :3]
                    if np.all(p > lo) and np.all(p < hi):
                        out[h] = True
                        break
                if out[h]:
                    break
            if out[h]:
                break
    return out
