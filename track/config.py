"""``TrackConfig``: every knob of live object tracking and partial re-optimisation.

The point tracker's and the rigid solve's fields are flat; each subsystem's fields sit in its
own nested config with its checks beside them: ``icp`` (refinement against the live depth,
:mod:`track.icp`), ``recover`` and ``predict`` (a lost step's recovery), ``settle`` (the
search over turns at rest, :mod:`track.settle`) and ``refine`` (:mod:`track.refine`).
Defaults follow the released code where it gives one, otherwise the simulated tabletop
with one 640x480 camera (``graspsplats bench track``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any


def _check(config: object, checks: dict[str, bool]) -> None:
    """Raise naming every field of ``config`` whose check in ``checks`` failed."""
    bad = [name for name, ok in checks.items() if not ok]
    if bad:
        values = ", ".join(f"{n}={getattr(config, n)!r}" for n in bad)
        raise ValueError(f"{type(config).__name__}: invalid value(s): {values}")


@dataclass(frozen=True)
class IcpConfig:
    """Refinement of each step's pose by ICP of the object's model onto the live depth
    (:func:`track.icp.refine_pose`, the model from :func:`track.model.model_surface`)."""

    every: int = 1
    """Refine every this many tracking steps (0: never; also switches off the model, the
    recovery and the settling search). Anchors the pose to the Gaussians so that a long
    turn does not fall behind."""
    iterations: int = 10
    """ICP iterations per refinement (at most; it stops when an increment is negligible)."""
    max_points: int = 400
    """At most this many model points (and twice as many live ones) per refinement."""
    max_corr_m: float = 0.01
    """Correspondence distance [m]; must exceed one step's prediction error."""
    tukey_m: float = 0.005
    """Tukey loss scale [m]: point-to-plane errors beyond it get no weight."""
    model_views: int = 9
    """Virtual views the model is rendered from once (0: the Gaussian centres, which sit a
    few mm inside the surface)."""
    model_px: int = 64
    """Edge of the model's virtual views [px]."""
    model_alpha: float = 0.7
    """Rendered alpha a model pixel needs (leaves out the silhouette's soft edge)."""
    model_voxel_m: float = 0.003
    """The rendered model is voxel-averaged to this edge [m]."""
    align_at_start: bool = True
    """At start, align the model once to the tracking cameras' depth (the Gaussians are
    not moved), so later refinements correct the motion, not the reconstruction's offset."""
    track_weight: float = 1.0
    """Weight of each tracked 3-D correspondence (per axis) relative to one live depth
    point: the tracks pin the directions the surface leaves free."""
    damping: float = 0.01
    """Each increment is damped by this fraction of its largest curvature: directions the
    depth does not pin down keep the prediction."""
    normal_radius_m: float = 0.008
    """Neighbourhood radius of the live points' normals [m]."""
    cell_px: int = 3
    """Cell edge of the model's own z-buffer [px] (its far side is not matched)."""
    self_occlusion_m: float = 0.008
    """A model point within this of its cell's nearest model point is on the front [m]."""
    occluded_m: float = 0.01
    """A model point this far behind the live depth is hidden by something else [m]."""
    dilate_px: int = 4
    """Live points are taken within this many pixels of the visible model's footprint."""
    stride_px: int = 2
    """Pixel stride of the live points [px]."""
    target_dist_m: float = 0.015
    """Live points farther than this from the predicted model are not the object [m]."""
    min_points: int = 30
    """Fewer model or live points than this: no refinement."""
    min_fitness: float = 0.3
    """A refinement matching less than this fraction of the visible model is dropped."""
    max_correction_deg: float = 5.0
    """A refinement that turns the prediction by more than this is dropped [deg] (real
    corrections are a few degrees)."""
    max_correction_m: float = 0.015
    """A refinement that moves the model's centroid by more than this is dropped [m]."""
    reanchor: bool = True
    """After an accepted refinement, re-derive the tracked points' reference positions
    with the refined pose, so the next 2-D solve starts from it."""

    def __post_init__(self) -> None:
        _check(
            self,
            {
                "every": self.every >= 0,
                "iterations": self.iterations >= 1,
                "model_views": self.model_views >= 0,
                "model_px": self.model_px >= 8,
                "model_voxel_m": self.model_voxel_m > 0,
                "max_corr_m": self.max_corr_m > 0,
                "tukey_m": self.tukey_m > 0,
                "normal_radius_m": self.normal_radius_m > 0,
                "cell_px": self.cell_px >= 1,
                "stride_px": self.stride_px >= 1,
                "min_points": self.min_points >= 6,
                "max_points": self.max_points >= self.min_points,
                "min_fitness": 0 <= self.min_fitness <= 1,
            },
        )


@dataclass(frozen=True)
class RecoverConfig:
    """What a step does when its 2-D solve is lost (needs ``icp.every``)."""

    enabled: bool = True
    """Try ICP from the predicted pose (:class:`PredictConfig`), then from the last pose,
    and apply a refinement that passes the checks instead of nothing."""
    min_visible: float = 0.5
    """Recover only where at least this share of the object's front at the predicted pose
    is not hidden by a live surface (:func:`track.model.visible_fraction`); otherwise the
    step is lost and the pose held (behind an occluder the sliver fits many poses)."""

    def __post_init__(self) -> None:
        _check(self, {"min_visible": 0 <= self.min_visible <= 1})


@dataclass(frozen=True)
class PredictConfig:
    """Where the recovery's ICP starts: the object carried on at constant velocity."""

    enabled: bool = True
    """Start from the motion over the last applied poses carried on to the frame's time
    (``Frame.stamp``; step counts where the stamps do not advance); off: the last pose."""
    span_steps: int = 4
    """The velocity is the mean motion over up to this many of the last applied steps (one
    step's motion is noisy)."""
    max_ahead_steps: float = 3.0
    """The prediction goes on for at most this many of the span's mean steps (a stale pair
    of poses after a long gap predicts nothing useful)."""

    def __post_init__(self) -> None:
        _check(
            self,
            {"span_steps": self.span_steps >= 1, "max_ahead_steps": self.max_ahead_steps >= 0},
        )


@dataclass(frozen=True)
class SettleConfig:
    """The search over turns about the vertical once the object rests
    (:func:`track.settle.search_yaw`): step-to-step tracking cannot see a uniformly
    coloured mug turn, but its handle, seen at rest, tells where it is."""

    search: bool = True
    """Search when the object has come to rest after a move, and apply a clearly better
    turn."""
    rest_steps: int = 4
    """The object rests when, over the last this many applied steps together (a window,
    not each step), it turned less than ``rest_deg`` and its centre moved less than
    ``rest_m``."""
    at_stop: bool = True
    """Run one search when tracking stops (the engine, ``graspsplats track``): the grasp
    that follows is planned on that pose."""
    every_s: float = 2.0
    """Also search when the object has rested this long since the last search [s of frame
    time] (0: only after a move): a turning mug may never show as a move."""
    rest_deg: float = 2.0
    """Most turn over the ``rest_steps`` window at rest [deg]."""
    rest_m: float = 0.004
    """Most shift of the centre over the ``rest_steps`` window at rest [m]."""
    yaw_steps: int = 24
    """Turns tried, evenly over the full circle (24: 15° apart)."""
    icp_iterations: int = 6
    """ICP iterations refining each tried turn (at 3x ``icp.max_corr_m`` and
    ``icp.tukey_m``: a turn about the model's centroid also shifts the body); twice as many
    for the best ones at the normal distances."""
    refine_best: int = 3
    """The best this many tried turns are refined finely and scored again."""
    min_turn_deg: float = 30.0
    """The best turn is applied only when it turns the object at least this much [deg]:
    smaller errors are the step-to-step refinement's, and the score peaks a few degrees off
    the true pose."""
    min_fitness: float = 0.6
    """... and when at least this fraction of the model's visible points has live depth
    within ``icp.max_corr_m`` (:func:`track.settle.pose_score`)."""
    min_changed: float = 0.03
    """... and when at least this fraction of the object's surface at the found turn lies
    more than ``changed_m`` from its surface now (a symmetric object fits as well turned)."""
    changed_m: float = 0.02
    """The distance ``min_changed`` counts the surface moved by [m]."""
    min_gain: float = 0.1
    """... and when it scores this much better than the current pose (a difference of
    explained fractions, :func:`track.settle.pose_score`)."""

    def __post_init__(self) -> None:
        _check(
            self,
            {
                "rest_steps": self.rest_steps >= 1,
                "every_s": self.every_s >= 0,
                "yaw_steps": self.yaw_steps >= 2,
                "icp_iterations": self.icp_iterations >= 1,
                "refine_best": self.refine_best >= 1,
            },
        )


@dataclass(frozen=True)
class RefineConfig:
    """Partial re-optimisation after a move (:func:`track.refine.refine_after_move`)."""

    iterations: int = 150
    """Adam steps of the re-optimisation."""
    dilate_px: int = 6
    """The before/after object masks are dilated by this many pixels [px at frame size]."""
    new_alpha: float = 0.5
    """Inside the region, pixels where the scene renders less alpha than this get new
    Gaussians from the live depth (surface never seen, e.g. under the object)."""
    new_stride_px: int = 2
    """Pixel stride when back-projecting depth into new Gaussians [px]."""
    max_new: int = 4000
    """At most this many Gaussians are added per re-optimisation."""
    render_width_px: int = 160
    """The masks are rendered at most this wide [px], then resized."""

    def __post_init__(self) -> None:
        _check(
            self,
            {
                "iterations": self.iterations >= 0,
                "new_stride_px": self.new_stride_px >= 1,
                "render_width_px": self.render_width_px >= 8,
            },
        )


@dataclass(frozen=True)
class TrackConfig:
    """Configuration of :class:`track.object_tracker.ObjectTracker` and :mod:`track.refine`."""

    # --- point selection -----------------------------------------------------------------
    num_points: int = 300
    """Points sampled per object and camera (released code: 300)."""
    max_cameras: int = 1
    """Of the cameras given to ``start``, keep at most this many with the most trackable
    points on the object (0: all); each kept camera is read and solved every step."""
    feature_quality: float = 0.005
    """``goodFeaturesToTrack`` quality level, relative to the best corner in the mask."""
    feature_min_distance_px: float = 3.0
    """Minimum distance between sampled points [px]; small objects need it small."""
    mask_alpha: float = 0.5
    """A pixel belongs to the object where its rendered alpha exceeds this."""
    mask_scale: float = 0.5
    """The object mask is rendered at this fraction of the image size (speed), then resized."""
    mask_erode_px: int = 2
    """The mask is eroded by this many pixels, so that points avoid the silhouette (where
    LK windows straddle the background)."""
    mask_depth_tol_m: float = 0.02
    """A mask pixel is kept only where the live depth is within this of the rendered
    object's depth [m]: drops pixels where something now stands in front of the object."""

    # --- 2-D tracking (Lucas-Kanade) -------------------------------------------------------
    lk_window_px: int = 11
    """LK window edge [px] (OpenCV default 21): a tabletop object is ~50 px across at
    640x480, and a window straddling the static table biases the flow towards zero."""
    lk_levels: int = 3
    """LK pyramid levels above the full image (OpenCV default 3)."""
    lk_max_iterations: int = 30
    """LK iterations per level."""
    fb_max_px: float = 1.0
    """Forward-backward check: a point is dropped when tracking it back lands farther than
    this from where it started [px]."""

    # --- lifting and outlier filtering --------------------------------------------------------
    depth_min_m: float = 0.05
    """Live depth below this is invalid [m]."""
    depth_max_m: float = 4.0
    """Live depth beyond this is invalid [m]."""
    depth_edge_m: float = 0.01
    """A point is dropped where its 3x3 depth neighbourhood spans more than this [m]: at
    depth edges a sub-pixel error in 2-D becomes a large jump in 3-D."""
    max_step_m: float = 0.05
    """Points that move more than this between two steps are dropped [m] (released code)."""
    dbscan_eps_m: float = 0.03
    """DBSCAN neighbourhood radius [m] (released code)."""
    dbscan_min_samples: int = 10
    """DBSCAN core-point neighbourhood size (released code)."""

    # --- rigid solve ---------------------------------------------------------------------
    ransac_iterations: int = 64
    """RANSAC hypotheses (3-point minimal samples) per solve."""
    ransac_threshold_m: float = 0.006
    """A correspondence is an inlier when the motion maps it within this [m]."""
    min_inliers: int = 12
    """Fewer inliers than this: tracking lost, nothing is applied."""
    max_residual_m: float = 0.004
    """Inlier RMS residual above this: tracking lost, nothing is applied [m]."""
    min_inlier_fraction: float = 0.3
    """Inliers below this fraction of the filtered points: tracking lost (a motion only a
    minority agree with is more likely a wrong one)."""
    max_step_rotation_deg: float = 30.0
    """A solved step that turns the object more than this is rejected [deg]."""

    # --- re-sampling -----------------------------------------------------------------------
    resample_fraction: float = 0.5
    """Re-sample a camera's points (from the mask at the tracked pose) when fewer than this
    fraction of its sampled points survive ..."""
    resample_min_points: int = 30
    """... or when fewer than this many survive, whichever is larger."""
    resample_cooldown_steps: int = 5
    """Steps between two re-samplings of one camera (rendering the mask costs far more than
    a step, and a small object may never offer more points)."""
    seed: int = 0
    """Seed of RANSAC's sampling."""

    # --- subsystems ------------------------------------------------------------------------
    icp: IcpConfig = field(default_factory=IcpConfig)
    """Refinement against the live depth."""
    recover: RecoverConfig = field(default_factory=RecoverConfig)
    """Recovery of a lost step by ICP."""
    predict: PredictConfig = field(default_factory=PredictConfig)
    """The constant-velocity prediction the recovery starts from."""
    settle: SettleConfig = field(default_factory=SettleConfig)
    """The search over turns at rest."""
    refine: RefineConfig = field(default_factory=RefineConfig)
    """Partial re-optimisation after a move."""

    def __post_init__(self) -> None:
        _check(
            self,
            {
                "num_points": self.num_points >= 3,
                "feature_quality": 0 < self.feature_quality < 1,
                "feature_min_distance_px": self.feature_min_distance_px >= 0,
                "mask_alpha": 0 < self.mask_alpha < 1,
                "mask_scale": 0 < self.mask_scale <= 1,
                "mask_erode_px": self.mask_erode_px >= 0,
                "lk_window_px": self.lk_window_px >= 3,
                "lk_levels": self.lk_levels >= 0,
                "fb_max_px": self.fb_max_px > 0,
                "depth_min_m": 0 <= self.depth_min_m < self.depth_max_m,
                "max_step_m": self.max_step_m > 0,
                "dbscan_eps_m": self.dbscan_eps_m > 0,
                "dbscan_min_samples": self.dbscan_min_samples >= 1,
                "ransac_iterations": self.ransac_iterations >= 1,
                "ransac_threshold_m": self.ransac_threshold_m > 0,
                "min_inliers": self.min_inliers >= 3,
                "resample_fraction": 0 <= self.resample_fraction <= 1,
            },
        )

    def with_overrides(self, **kw: Any) -> TrackConfig:
        """A copy with the given fields replaced; ``None`` values are ignored (CLI helper).
        A nested field is named ``"icp.every"`` (``**{"icp.every": 0}``) or given as a dict
        (``icp={"every": 0}``)."""
        nested: dict[str, dict[str, Any]] = {}
        flat: dict[str, Any] = {}
        for key, value in kw.items():
            if value is None:
                continue
            head, _, sub = key.partition(".")
            if sub:
                nested.setdefault(head, {})[sub] = value
            elif isinstance(value, dict):
                nested.setdefault(head, {}).update(value)
            else:
                flat[key] = value
        names = {f.name for f in fields(self)}
        unknown = sorted(set(flat) - names)
        for head, sub in nested.items():
            inner = getattr(self, head) if head in names else None
            known = {f.name for f in fields(inner)} if is_dataclass(inner) else set()
            unknown += [f"{head}.{s}" for s in sub if s not in known]
        if unknown:
            raise ValueError(f"TrackConfig has no field(s) {sorted(unknown)}")
        for head, sub in nested.items():
            flat[head] = replace(flat.get(head, getattr(self, head)), **sub)
        return replace(self, **flat)
