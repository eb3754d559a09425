"""Settling: a search over turns of the object about the vertical once it rests.

A uniformly coloured mug gives the 2-D tracker nothing that turns with it, and ICP from one
step to the next catches only part of each step, so after a long turn the pose can be far off
although every step looked plausible. Only the handle tells the turn: :func:`search_yaw`
tries turns over the whole circle, refines each by a short ICP and scores it against the live
depth (:func:`pose_score`); a clearly better one is accepted (:class:`YawSearch`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from robot_io.frame import Frame
from robot_io.geometry import backproject
from track.config import TrackConfig
from track.icp import point_to_plane_icp, prepare_target
from track.model import visible_model_points, visible_points
from track.rigid import transform


@dataclass(frozen=True)
class YawSearch:
    """A search over turns about the vertical (:func:`search_yaw`)."""

    T: np.ndarray  # [4,4] the best-scoring total motion (= T_now when not accepted)
    yaw_deg: float  # the best hypothesis' turn from T_now about the vertical [deg]
    score: float  # its score (:func:`pose_score`)
    score_now: float  # the score of T_now (refined as the turns are)
    fitness: float  # the best turn's fitness (:func:`pose_score`)
    changed: float  # fraction of the surface the best turn moves settle.changed_m off it
    accepted: bool
    reason: str  # why not accepted ("" when accepted)
    seconds: float

    def summary(self) -> dict[str, object]:
        """The figures a status line or a JSON report shows."""
        return {
            "accepted": self.accepted,
            "turn_deg": round(self.yaw_deg, 1),
            "score": round(self.score, 3),
            "score_before": round(self.score_now, 3),
            "reason": self.reason,
            "seconds": round(self.seconds, 3),
        }


def live_region(
    p_model: np.ndarray,  # [N,3] the model at the current pose (world)
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> np.ndarray:  # [M,3] world
    """Live depth points where the object could be after any turn about the vertical: in
    the upright cylinder the model sweeps, grown by ``icp.max_corr_m``, above its lowest
    point (the support) by ``icp.max_corr_m``."""
    c = p_model.mean(0)
    r = float(np.linalg.norm(p_model[:, :2] - c[:2], axis=1).max()) + config.icp.max_corr_m
    z0 = float(p_model[:, 2].min()) + config.icp.max_corr_m
    z1 = float(p_model[:, 2].max()) + config.icp.max_corr_m
    out = []
    for f in frames:
        p, _ = backproject(f.depth, f.K, f.T_world_cam, config.icp.stride_px)
        keep = (np.linalg.norm(p[:, :2] - c[:2], axis=1) < r) & (p[:, 2] > z0) & (p[:, 2] < z1)
        out.append(p[keep])
    return np.concatenate(out) if out else np.zeros((0, 3))


def pose_score(
    model_ref: np.ndarray,  # [N,3] the object's surface at the reference pose
    T: np.ndarray,  # [4,4] total motion to score
    frames: Sequence[Frame],
    live: np.ndarray,  # [M,3] the live points to explain (:func:`live_region`)
    config: TrackConfig = TrackConfig(),
    live_tree: object | None = None,  # cKDTree over ``live``, when the caller has one
) -> tuple[float, float]:  # (score in [-1, 1], fitness in [0, 1])
    """How well the model at ``T`` explains what the cameras see. The score: the fraction
    of ``live`` within ``icp.max_corr_m`` of a visible model point, less the fraction of
    visible model points the cameras see through (in front of the live depth by more than
    that). Both halves are needed: a handle turned behind the body is not seen through,
    and a handle turned out into the open is not in the live points. The fitness: the
    fraction of visible model points with a live point that near (a pose off the object
    explains little of the model, however much clutter the live points hold)."""
    from scipy.spatial import cKDTree

    tol = config.icp.max_corr_m
    pred = transform(T, np.asarray(model_ref, np.float64))
    visible, through = [], 0
    for f in frames:
        vis, u, v = visible_model_points(pred, f, config)
        i = np.nonzero(vis)[0]
        if len(i) == 0:
            continue
        z_live = f.depth[v[i], u[i]].astype(np.float64)
        p_cam = transform(np.linalg.inv(f.T_world_cam), pred[i])
        valid = (z_live >= config.depth_min_m) & (z_live <= config.depth_max_m)
        through += int((valid & (p_cam[:, 2] < z_live - tol)).sum())
        visible.append(pred[i])
    if not visible or len(live) == 0:
        return -1.0, 0.0
    seen = np.concatenate(visible)
    d, _ = cKDTree(seen).query(live, distance_upper_bound=tol)
    tree = live_tree if live_tree is not None else cKDTree(live)
    d_model, _ = tree.query(seen, distance_upper_bound=tol)
    return float(np.isfinite(d).mean()) - through / len(seen), float(np.isfinite(d_model).mean())


def search_yaw(
    model_ref: np.ndarray,  # [N,3] the object's surface at the reference pose
    T_now: np.ndarray,  # [4,4] the current total motion
    frames: Sequence[Frame],
    config: TrackConfig = TrackConfig(),
) -> YawSearch:
    """Turn the model about the vertical through its centre in ``settle.yaw_steps`` even
    steps, refine each turn by a short ICP, and score every result against the live depth
    (:func:`pose_score`); the best is accepted only when it turns the object at least
    ``settle.min_turn_deg``, scores ``settle.min_gain`` better than ``T_now`` (refined the
    same way), matches ``settle.min_fitness`` of its visible points and moves
    ``settle.min_changed`` of the surface (``YawSearch.reason`` says which failed; the
    module docstring says why), as long as a camera sees the part that tells the turn."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    t0 = time.perf_counter()
    T_now = np.asarray(T_now, np.float64)
    model_ref = np.asarray(model_ref, np.float64)
    p_now = transform(T_now, model_ref)
    live = live_region(p_now, frames, config)
    k = config.settle.yaw_steps
    # Coarse to fine: a turn about the model's centroid, not the body's axis, also shifts
    # the body (a mug's handle pulls the centroid off its axis by 1-2 cm).
    icp = config.icp
    coarse = replace(
        config,
        icp=replace(
            icp,
            iterations=config.settle.icp_iterations,
            max_corr_m=3 * icp.max_corr_m,
            tukey_m=3 * icp.tukey_m,
        ),
    )
    fine = replace(config, icp=replace(icp, iterations=2 * config.settle.icp_iterations))
    c = p_now.mean(0)
    prepared = prepare_target(live, icp) if len(live) >= icp.min_points else None

    def refine(T_h: np.ndarray, cfg: TrackConfig) -> np.ndarray:
        source = visible_points(transform(T_h, model_ref), frames, cfg)
        if prepared is None or len(source) < cfg.icp.min_points:
            return T_h
        T_c, _, _ = point_to_plane_icp(source, live, cfg.icp, prepared=prepared)
        return T_c @ T_h

    def scored(T_h: np.ndarray) -> tuple[float, float]:
        tree = prepared[0] if prepared is not None else None
        return pose_score(model_ref, T_h, frames, live, config, tree)

    tried = []  # (score, fitness, T): the current pose first, then the turns
    for yaw in np.arange(k) * (360.0 / k):
        R = Rotation.from_euler("z", yaw, degrees=True).as_matrix()
        T_turn = np.eye(4)
        T_turn[:3, :3], T_turn[:3, 3] = R, c - R @ c
        T_h = refine(T_turn @ T_now, coarse)
        tried.append((*scored(T_h), T_h))
    scores = [t[0] for t in tried]
    # The current pose and the best few coarse turns are refined finely and scored again:
    # the current one the same way as the others, so that the comparison is fair (the
    # reconstruction matches the live depth best a little off the true pose).
    finals = {}
    for i in dict.fromkeys([0, *(np.argsort(scores[1:])[::-1][: config.settle.refine_best] + 1)]):
        T_h = refine(tried[i][2], fine)
        finals[int(i)] = (*scored(T_h), T_h)
    score_now = finals[0][0]
    i_best = max((i for i in finals if i), key=lambda i: finals[i][0], default=0)
    score, fitness, T_best = finals[i_best]
    step = T_best @ np.linalg.inv(T_now)
    yaw_deg = float(np.degrees(np.arctan2(step[1, 0], step[0, 0])))
    gain = config.settle.min_gain
    # A symmetric object (a block turned by 90° or 180°) fits the depth as well turned:
    # then the two fits cover the same surface, and which one is right is unknowable. A
    # mug's turn moves its handle well off the surface it had.
    d, _ = cKDTree(p_now).query(transform(T_best, model_ref))
    changed = float((d > config.settle.changed_m).mean()) if len(d) else 0.0
    reason = ""
    if prepared is None:
        reason = f"too few live points ({len(live)} < {config.icp.min_points})"
    elif abs(yaw_deg) < config.settle.min_turn_deg:
        reason = f"the best turn is {yaw_deg:.0f}°, under {config.settle.min_turn_deg:.0f}°"
    elif score < score_now + gain:
        reason = f"no turn scores {gain:.2f} better ({score:.2f} against {score_now:.2f})"
    elif fitness < config.settle.min_fitness:
        reason = f"the best turn's fitness {fitness:.2f} < {config.settle.min_fitness:.2f}"
    elif changed < config.settle.min_changed:
        reason = (
            f"the object looks the same turned by {yaw_deg:.0f}° (only {changed:.1%} of its "
            f"surface moves more than {config.settle.changed_m * 100:g} cm)"
        )
    return YawSearch(
        T=T_best.copy() if not reason else T_now.copy(),
        yaw_deg=yaw_deg,
        score=score,
        score_now=score_now,
        fitness=fitness,
        changed=changed,
        accepted=not reason,
        reason=reason,
        seconds=time.perf_counter() - t0,
    )
