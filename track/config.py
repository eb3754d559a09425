"""``TrackConfig``: every knob of live object tracking and partial re-optimisation.

Defaults are the released code's where it gives one (300 points per object, points that move
less than 0.05 m per step, largest DBSCAN cluster with eps 0.03 m / 10 samples) and otherwise
chosen on the simulated tabletop with one 640x480 camera (see ``graspsplats bench track``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace


@dataclass(frozen=True)
class TrackConfig:
    """Configuration of :class:`track.object_tracker.ObjectTracker` and :mod:`track.refine`."""

    # --- point selection -----------------------------------------------------------------
    num_points: int = 300
    """Points sampled per object and camera (released code: 300)."""
    max_cameras: int = 1
    """Of the cameras given to ``start``, the ones with the most trackable points on the
    object are kept, at most this many (0 = all): each kept camera is read and solved every
    step, and a second one halved the rate with the simulator's render in the loop, while
    the camera that sees the object best is not always the same one (an object hidden from
    the left camera had no points at all there)."""
    feature_quality: float = 0.005
    """``goodFeaturesToTrack`` quality level, relative to the best corner in the mask."""
    feature_min_distance_px: float = 3.0
    """Minimum distance between sampled points [px]; small objects need it small."""
    mask_alpha: float = 0.5
    """A pixel belongs to the object where its rendered alpha exceeds this."""
    mask_scale: float = 0.5
    """The object mask is rendered at this fraction of the image size (speed), then resized."""
    mask_erode_px: int = 2
    """The mask is eroded by this many pixels so that points avoid the silhouette, where
    the rendered and the real outline disagree and LK windows straddle the background."""
    mask_depth_tol_m: float = 0.02
    """A mask pixel is kept only where the live depth is within this of the rendered object
    depth [m]: drops pixels where something now stands in front of the object."""

    # --- 2-D tracking (Lucas-Kanade) -------------------------------------------------------
    lk_window_px: int = 11
    """LK window edge [px] (OpenCV default 21). Smaller, because a tabletop object is only
    ~50 px across at 640x480 and a 21 px window straddling the static table biases the
    flow towards zero (180° turn of the toy block: 34° final error with 21, 18° with 11)."""
    lk_levels: int = 3
    """LK pyramid levels above the full image (OpenCV default 3)."""
    lk_max_iterations: int = 30
    """LK iterations per level."""
    fb_max_px: float = 1.0
    """Forward-backward check: a point is dropped when tracking it back lands farther than
    this from where it started [px]."""

    # --- lifting and outlier filtering --------------------------------------------------------
    depth_min_m: float = 0.05
    """Live depth below this [m] is invalid."""
    depth_max_m: float = 4.0
    """Live depth beyond this [m] is invalid."""
    depth_edge_m: float = 0.01
    """A point is dropped where its 3x3 depth neighbourhood spans more than this [m]: at
    depth edges a sub-pixel error in 2-D becomes a large jump in 3-D."""
    max_step_m: float = 0.05
    """Points that move more than this between two steps are dropped (released code: 0.05)."""
    dbscan_eps_m: float = 0.03
    """DBSCAN neighbourhood radius [m] (released code: 0.03)."""
    dbscan_min_samples: int = 10
    """DBSCAN core-point neighbourhood size (released code: 10)."""

    # --- rigid solve ---------------------------------------------------------------------
    ransac_iterations: int = 64
    """RANSAC hypotheses (3-point minimal samples) per solve."""
    ransac_threshold_m: float = 0.006
    """A correspondence is an inlier when the motion maps it within this [m]."""
    min_inliers: int = 12
    """Fewer inliers than this: tracking lost, nothing is applied."""
    max_residual_m: float = 0.004
    """Inlier RMS residual above this [m]: tracking lost, nothing is applied."""
    min_inlier_fraction: float = 0.3
    """Inliers below this fraction of the filtered points: tracking lost (a motion that only
    a minority agree with is more likely a wrong one)."""
    max_step_rotation_deg: float = 30.0
    """A solved step that turns the object more than this [deg] is rejected as implausible."""

    # --- re-sampling -----------------------------------------------------------------------
    resample_fraction: float = 0.5
    """Points are re-sampled (from the mask rendered at the tracked pose) when fewer than
    this fraction of a camera's sampled points survive."""
    resample_min_points: int = 30
    """... or when fewer than this many survive, whichever is larger."""
    resample_cooldown_steps: int = 5
    """Steps between two re-samplings of one camera: rendering the mask costs far more than
    a tracking step, and a small object may never offer more points."""
    seed: int = 0
    """Seed of RANSAC's sampling."""

    # --- refinement against the live depth (ICP, :mod:`track.icp`) ------------------------
    icp_every: int = 1
    """Refine the pose by ICP of the object's Gaussian centres onto the live depth every this
    many steps (0: never). Without it a 180° turn ends 17-26° short (LK bias and re-sampling
    at the current estimate's error add up); with it the Gaussians anchor the pose."""
    icp_iterations: int = 10
    """ICP iterations per refinement (at most; it stops when an increment is negligible)."""
    icp_max_points: int = 400
    """At most this many model points (and twice as many live ones) per refinement."""
    icp_max_corr_m: float = 0.01
    """ICP correspondence distance [m]: must exceed one step's prediction error."""
    icp_tukey_m: float = 0.005
    """Tukey loss scale [m]: point-to-plane errors beyond it get no weight."""
    icp_model_views: int = 9
    """Virtual views the object's surface is rendered from once, for the refinement's model
    (0: use the Gaussian centres, which sit a few mm inside the surface)."""
    icp_model_px: int = 64
    """Edge of the virtual views [px]."""
    icp_model_alpha: float = 0.7
    """Rendered alpha a model pixel needs (the silhouette's soft edge is left out)."""
    icp_model_voxel_m: float = 0.003
    """The rendered model is voxel-averaged to this edge [m]."""
    icp_align_at_start: bool = True
    """In ``start``, the rendered model is ICP-aligned to the tracking cameras' depth once
    (the Gaussians are not moved): later refinements then correct the motion, not the
    reconstruction's small offset from those cameras."""
    icp_track_weight: float = 1.0
    """Weight of each tracked 3-D correspondence (per axis) in the refinement, relative to
    one live depth point: they pin the directions the surface leaves free."""
    icp_damping: float = 0.01
    """Each ICP increment is damped by this fraction of its largest curvature: directions
    the depth does not pin down (a flat face sliding in its plane) keep the prediction."""
    icp_normal_radius_m: float = 0.008
    """Neighbourhood radius of the live points' normals [m]."""
    icp_cell_px: int = 3
    """Cell size of the model's own z-buffer [px] (its far side is not matched)."""
    icp_self_occlusion_m: float = 0.008
    """A model point within this of its cell's nearest model point counts as its front [m]."""
    icp_occluded_m: float = 0.01
    """A model point this far behind the live depth is hidden by something else [m]."""
    icp_dilate_px: int = 4
    """Live points are taken within this many pixels of the visible model's footprint."""
    icp_stride_px: int = 2
    """Pixel stride of the live points."""
    icp_target_dist_m: float = 0.015
    """Live points farther than this from the predicted model are not the object [m]."""
    icp_min_points: int = 30
    """Fewer model or live points than this: no refinement."""
    icp_min_fitness: float = 0.3
    """A refinement that matches fewer than this fraction of the visible model is dropped."""
    icp_max_correction_deg: float = 5.0
    """A refinement that turns the prediction by more than this is dropped [deg]: real
    corrections are a few degrees (a step of the medium turn is at most 6°), and with 10°
    one bad fit turned the hard motion's last step by 7°."""
    icp_max_correction_m: float = 0.015
    """A refinement that moves the model's centroid by more than this is dropped [m]."""
    icp_reanchor: bool = True
    """After an accepted refinement, the tracked points' reference positions are re-derived
    with the refined pose, so the next 2-D solve starts from it instead of re-deriving the
    error its points were sampled with."""
    icp_recover: bool = True
    """When the 2-D solve is lost, try ICP from the predicted pose (``predict_motion``),
    then, if that fails its checks, from the last pose; a refinement that passes the checks
    (fitness, correction bounds) is applied instead of nothing."""
    predict_motion: bool = True
    """The recovery's ICP starts where the object would be at constant velocity: the motion
    over the last applied poses (``predict_span``), carried on to the frame's time (``Frame.stamp``;
    step counts where the stamps do not advance). A textureless mug turning 180° loses its
    2-D points for most of the turn; from the last pose each ICP caught up only 2-4° of a
    4-6° step, so the turn ended 103° short. (Refining the prediction as well as the 2-D
    solve on every step, and applying the better depth fit, was tried and dropped: the
    track bench's hard motion, which passes behind the mug, missed its target in 2 of 3
    runs with it, 0 of 5 without.)"""
    recover_min_visible: float = 0.5
    """The recovery runs only where at least this share of the object's front (at the
    predicted pose) is not hidden by a live surface (:func:`track.icp.visible_fraction`);
    otherwise the step is lost and the pose held. Behind the hard motion's occluder the
    recovery drifted the block 3-4° a frame, to 12-45° off in 3 of 6 runs."""
    predict_span: int = 4
    """The velocity is the mean motion over up to this many of the last applied steps. One
    step's motion is noisy: a 13-point 2-D solve behind the hard motion's occluder jumped
    6°, and carried on over the hidden frames that drifted the block 45° off (1 run in 3;
    the bench's hard motion met its target in 1 of 3 runs with a span of 1)."""
    predict_max_fraction: float = 3.0
    """The prediction goes on for at most this many of the span's mean steps (a stale pair
    of poses after a long gap predicts nothing useful)."""

    # --- settling: a search over turns about the vertical once the object rests ----------
    settle_search: bool = True
    """When the object has come to rest after a move, search turns about the vertical
    (:func:`track.icp.search_yaw`) and apply a clearly better one: step-to-step tracking
    cannot see a uniformly coloured mug turn, but its handle, seen at rest, tells where it
    is."""
    settle_rest_steps: int = 4
    """The object rests when, over the last this many applied steps together, it turned
    less than ``settle_rest_deg`` and its centre moved less than ``settle_rest_m`` (a
    window, not each step: a 10 cm push over 3 s moves 3 mm per step at 10 Hz). A search
    runs once it rests after a move or a lost step, and otherwise every
    ``settle_every_s``."""
    settle_at_stop: bool = True
    """The engine (and ``graspsplats track``) runs one search when tracking stops: the
    grasp that follows is planned on that pose."""
    settle_every_s: float = 2.0
    """A search also runs when the object has rested this long since the last one [s of
    frame time] (0: only after a move): a turning, uniformly coloured mug looks unchanged
    to the 2-D tracker (its points on the body rightly see no motion; the handle's few
    are outvoted), so its turn may never show as a move."""
    settle_rest_deg: float = 2.0
    """See ``settle_rest_steps`` [deg over the window]."""
    settle_rest_m: float = 0.004
    """See ``settle_rest_steps`` [m over the window]."""
    settle_yaw_steps: int = 24
    """Turns tried: this many, evenly over the full circle (15° apart)."""
    settle_icp_iterations: int = 6
    """ICP iterations refining each tried turn (with 3x the correspondence distance and
    Tukey scale: a turn about the model's centroid also shifts the body), twice as many
    for the best ones at the normal distances."""
    settle_refine_best: int = 3
    """The best this many tried turns are refined finely and scored again."""
    settle_min_turn_deg: float = 30.0
    """A search's best turn is applied only when it turns the object at least this much
    [deg]: smaller errors are the step-to-step refinement's, and the score peaks a few
    degrees off the true pose (the reconstruction is not the object), so a search that
    moved the pose by less made it worse (with no motion at all, 2-11°)."""
    settle_min_fitness: float = 0.6
    """... and when at least this fraction of the model's visible points has live depth
    within ``icp_max_corr_m`` of it (:func:`track.icp.pose_score`)."""
    settle_min_changed: float = 0.03
    """... and when at least this fraction of the object's surface at the found turn lies
    more than ``settle_changed_m`` from its surface now: a symmetric object fits as well
    turned (a block turned by 180° was accepted with a score 0.15 better), while a turn
    moves a mug's handle off its old surface. Measured: the bench scenes' models turned
    about their centres by 90°, 180° and 270°: block 0-1.3 %, mugs 2.5-16 %, pan 3-5 %,
    screwdriver 7-43 %; the turns the dynamic bench's searches found: block 1.5-2.5 % (2.0
    and 2.1 % were applied with 0.02), mugs 4.5-8.7 %."""
    settle_changed_m: float = 0.02
    """See ``settle_min_changed`` [m]."""
    settle_min_gain: float = 0.1
    """A turn is applied only when it scores this much better than the current pose
    (:func:`track.icp.pose_score`, a difference of explained fractions). In the dynamic
    bench a mug's found handle scored 0.2-0.4 better; a symmetric block turned by 90° or
    180° scored up to 0.07 better (the reconstruction is not quite symmetric), and 0.05
    let those through."""

    # --- partial re-optimisation -----------------------------------------------------------
    refine_iterations: int = 150
    """Adam steps of the partial re-optimisation."""
    refine_dilate_px: int = 6
    """The before/after object masks are dilated by this many pixels [at frame size]."""
    refine_new_alpha: float = 0.5
    """Inside the region, pixels where the scene renders less alpha than this get new
    Gaussians from the live depth (surface that was never seen, e.g. under the object)."""
    refine_new_stride: int = 2
    """Pixel stride when back-projecting depth into new Gaussians."""
    refine_max_new: int = 4000
    """At most this many Gaussians are added per re-optimisation."""
    refine_render_width: int = 160
    """Masks for the re-optimisation are rendered at most this wide [px] (then resized)."""

    def __post_init__(self) -> None:
        checks = {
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
            "icp_every": self.icp_every >= 0,
            "icp_iterations": self.icp_iterations >= 1,
            "icp_model_views": self.icp_model_views >= 0,
            "icp_model_px": self.icp_model_px >= 8,
            "icp_model_voxel_m": self.icp_model_voxel_m > 0,
            "icp_max_corr_m": self.icp_max_corr_m > 0,
            "icp_tukey_m": self.icp_tukey_m > 0,
            "icp_normal_radius_m": self.icp_normal_radius_m > 0,
            "icp_cell_px": self.icp_cell_px >= 1,
            "icp_stride_px": self.icp_stride_px >= 1,
            "icp_min_points": self.icp_min_points >= 6,
            "icp_max_points": self.icp_max_points >= self.icp_min_points,
            "icp_min_fitness": 0 <= self.icp_min_fitness <= 1,
            "predict_span": self.predict_span >= 1,
            "recover_min_visible": 0 <= self.recover_min_visible <= 1,
            "predict_max_fraction": self.predict_max_fraction >= 0,
            "settle_rest_steps": self.settle_rest_steps >= 1,
            "settle_every_s": self.settle_every_s >= 0,
            "settle_yaw_steps": self.settle_yaw_steps >= 2,
            "settle_icp_iterations": self.settle_icp_iterations >= 1,
            "settle_refine_best": self.settle_refine_best >= 1,
            "refine_iterations": self.refine_iterations >= 0,
            "refine_new_stride": self.refine_new_stride >= 1,
            "refine_render_width": self.refine_render_width >= 8,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            values = ", ".join(f"{n}={getattr(self, n)!r}" for n in bad)
            raise ValueError(f"TrackConfig: invalid value(s): {values}")

    def with_overrides(self, **kw: object) -> TrackConfig:
        """A copy with the given fields replaced; ``None`` values are ignored (CLI helper)."""
        names = {f.name for f in fields(self)}
        unknown = sorted(set(kw) - names)
        if unknown:
            raise ValueError(f"TrackConfig has no field(s) {unknown}")
        return replace(self, **{k: v for k, v in kw.items() if v is not None})
