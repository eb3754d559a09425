"""``GraspConfig``: every knob of the grasp sampler, with a documented default;
``SurfaceConfig``: how ``grasp.scene_grasps`` renders a part's surface, and
``SCENE_GRASP_CONFIG``, the sampler's settings for such rendered surfaces."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from grasp.gripper import FRANKA_HAND, GripperConfig


@dataclass(frozen=True)
class GraspConfig:
    """GPG-style antipodal sampling on Gaussians (Ji et al., CoRL 2024, §3.2); defaults from
    the released code's GPD settings where it has one, else measured on the GPD mug cloud."""

    gripper: GripperConfig = field(default_factory=lambda: FRANKA_HAND)
    """Gripper geometry (grasp frame convention in ``grasp.gripper``)."""
    num_samples: int = 300
    """Points sampled from the part (the released code: 500 per object, 2000 per scene)."""
    num_orientations: int = 8
    """Hand rotations about the curvature axis, evenly over [-90°, 90°] (released code: 8)."""
    num_placements: int = 10
    """Hand offsets along the closing axis per orientation (released code: 10)."""
    frame_radius_m: float = 0.01
    """Neighbourhood radius of the local frame M(p) = Σ n nᵀ (GPD's nn_radius)."""
    init_bite_m: float = 0.01
    """How far past the sampled point the fingertips start, along the approach."""
    max_advance_m: float = 0.04
    """Furthest the hand is pushed forward from its start before it would touch something."""
    voxel_m: float = 0.003
    """Workspace points are merged into voxels this big (means; 0 = off), like GPD's 3 mm."""
    palm_voxel_m: float = 0.008
    """Coarser voxels for the palm's collision check (it is grown by half their diagonal)."""
    collision_margin_m: float = 0.002
    """Clearance added around every gripper box (sensor noise, calibration)."""
    min_points: int = 5
    """Part points that must lie between the pads (the closing region)."""
    min_part_fraction: float = 0.0
    """Least share of the points between the pads that must be the part (0 = any): keeps
    hands that would close on the part *and* its neighbour (handle + body) out."""
    min_contact_part_fraction: float = 0.0
    """Least share of each pad's contact points (those within ``contact_tolerance_m`` of the
    outermost point on that side) that must be the part (0 = any): the pads must meet the
    part first, not the neighbour beside it, even where the part fills the closing region."""
    open_clearance_m: float = 0.0
    """Least room left beside the object on each side at full opening: hands whose object
    (between the pads) is wider than the opening less twice this are dropped. The fingers
    come down open, and where the surface the hands see lies inside the true one (rendered
    Gaussians: ~3 mm on a mug's outer wall) the widest hands land a pad on the rim."""
    friction_deg: float = 20.0
    """Half-angle of the friction cone for the antipodal test (released code: 20°)."""
    non_antipodal_fallback: bool = False
    """Also return the hands that hold the part outside the cone, after every antipodal one,
    best-aligned contact normals first, flagged ``antipodal=False`` (for surfaces whose
    normals are too rough for the cone, such as rendered Gaussians): with no hand inside the
    cone they are the answer instead of no grasp, and where the few antipodal ones are out
    of the arm's reach the executor tries them next. False: antipodal hands only."""
    contact_tolerance_m: float = 0.003
    """Points within this of the outermost point on each side form that finger's contact."""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """World 'up'; approaches are measured against 'down' = -up."""
    max_approach_angle_deg: float | None = 45.0
    """Keep hands whose approach is within this of 'down' (released code: 45°); None = any."""
    workspace_min_m: tuple[float, float, float] | None = None
    """Optional lower corner of the box the grasp centre must lie in (world)."""
    workspace_max_m: tuple[float, float, float] | None = None
    """Optional upper corner of that box (world)."""
    table_clearance_m: float = 0.0
    """With a table plane given: every box corner must be at least this far above it."""
    gaussian_extent_sigmas: float = 1.0
    """The workspace grows by this many σ of the part's largest Gaussian axis."""
    weight_antipodal: float = 1.0
    """Score weight of the contact normals' alignment with the contact line."""
    weight_support: float = 0.5
    """Score weight of the number of part points between the pads (saturates at 4·min)."""
    weight_centring: float = 0.5
    """Score weight of the object being centred between the pads (y and z)."""
    weight_vertical: float = 0.25
    """Score weight of the approach being close to 'down' (0 = no preference)."""
    weight_purity: float = 0.0
    """Score weight of the part's share of the points between the pads (0 = ignored)."""
    recentre: bool = True
    """Move each returned hand along its closing axis so that what lies between the pads is
    centred (when the moved hand is still collision-free and above the table): the sampled
    placements are ~7 mm apart, and a hand whose object sits against one pad pushes it away
    as the fingers close (GPG likewise centres the hand on the object)."""
    nms_distance_m: float = 0.01
    """Grasps closer than this (centres) and ``nms_angle_deg`` count as the same grasp."""
    nms_angle_deg: float = 20.0
    """Rotation angle below which two nearby grasps count as the same (180° symmetric)."""
    max_grasps: int = 100
    """Most grasps returned after suppression."""
    seed: int = 0
    """Random seed of the point sampling (a ``rng`` argument overrides it)."""

    def score_weights(self) -> tuple[float, float, float, float, float]:
        """The hand score's weights, in the order of its terms: antipodal, support,
        centring, vertical, purity."""
        return (
            self.weight_antipodal,
            self.weight_support,
            self.weight_centring,
            self.weight_vertical,
            self.weight_purity,
        )

    def __post_init__(self) -> None:
        for name in ("num_samples", "num_orientations", "num_placements", "max_grasps"):
            if getattr(self, name) < 1:
                raise ValueError(f"GraspConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.min_points < 1:
            raise ValueError(f"GraspConfig.min_points must be >= 1, got {self.min_points}")
        if not 0.0 <= self.min_contact_part_fraction <= 1.0:
            raise ValueError(
                "GraspConfig.min_contact_part_fraction must be in [0, 1], got "
                f"{self.min_contact_part_fraction}"
            )
        if not 0.0 <= self.min_part_fraction <= 1.0:
            raise ValueError(
                f"GraspConfig.min_part_fraction must be in [0, 1], got {self.min_part_fraction}"
            )
        if not 0.0 <= self.open_clearance_m < self.gripper.max_opening_m / 2:
            raise ValueError(
                "GraspConfig.open_clearance_m must be in [0, half the gripper's opening), got "
                f"{self.open_clearance_m}"
            )
        if not 0.0 < self.friction_deg < 90.0:
            raise ValueError(
                f"GraspConfig.friction_deg must be in (0, 90), got {self.friction_deg}"
            )
        if self.frame_radius_m <= 0:
            raise ValueError(f"GraspConfig.frame_radius_m must be > 0, got {self.frame_radius_m}")
        if (self.workspace_min_m is None) != (self.workspace_max_m is None):
            raise ValueError("GraspConfig.workspace_min_m and workspace_max_m go together")


@dataclass(frozen=True)
class SurfaceConfig:
    """How the dense surface around a part is rendered from the Gaussians."""

    dense_margin_m: float = 0.05
    """The rendered region is the part's box grown by this (fingers reach this far)."""
    views: int = 5
    """Most views rendered (picked far apart among the observing directions)."""
    resolution_px: int = 112
    """Side of each square view in pixels (~1.5 mm pixels over the mug-handle region)."""
    max_pixel_m: float = 0.002
    """Larger regions (a whole pan) get more pixels, up to ``max_resolution_px``, so that a
    pixel stays this small: at 112 px a pan's 12 mm handle was 3 pixels, and gone. Measured
    on the 3 static-bench scenes: the pan (object) got grasps in 1 of 3 at 112 px and 3 of 3
    with this, and seed 0's mug handle 5 grasps instead of 1 (only 1 was unreachable)."""
    max_resolution_px: int = 160
    """Most pixels per side of a view (224 cost the pan twice the time of 160: 226 ms)."""
    view_distance_m: float = 0.45
    """Camera distance from the part for views synthesised without camera positions."""
    min_alpha: float = 0.7
    """Pixels whose accumulated opacity is below this are not surface (edges, holes)."""
    part_threshold: float = 0.5
    """A pixel is the part where the part's share of its opacity is at least this."""
    max_depth_jump_fraction: float = 0.03
    """Pixels whose depth differs from a neighbour's by more than this fraction of the
    depth straddle an edge (flying pixels between surfaces): dropped."""
    normal_step_px: int = 2
    """Normals from depth differences this many pixels apart (smoother than 1)."""
    collision_min_opacity: float = 0.02
    """Gaussian centres outside the dense region (and, with ``hole_fill_m``, inside it where
    nothing rendered), at least this opaque, stand in for the rest of the scene (collision
    only). Surfaces the scan saw only at a grazing angle or thin (a cabinet's front beside
    the mug, a mug's rim) were left as Gaussians of opacity 0.01-0.03, which 0.05 dropped:
    the palm of 2 of the 6 top mug-handle grasps (six simulated scenes) then sat in the
    true geometry; at 0.02 and 0.03 none did, and all 18 handle grasps were right."""
    table_cull_m: float = 0.008
    """With a table plane: Gaussians whose centre lies this close above it (or below it),
    other than the part's, are not rendered but replaced by the opaque plane [m] (-1 =
    render them all). Rendering the 5 views of a handle took 36-56 ms with them and 20-28 ms
    with the plane instead (six simulated scenes, mug / screwdriver / pan handles)."""
    hole_fill_m: float = 0.006
    """Opaque Gaussians inside the rendered region whose centre has no rendered surface
    point within this [m] join the cloud as centres (0 = off): thin rims and edges render
    only as edge pixels, which are dropped."""
    table_band_m: float = 0.008
    """Points this close above the table plane are left out: the plane test (no gripper box
    below the table) covers them exactly. The rendered table lies up to ~6 mm above the
    true plane next to objects (soft Gaussians, measured on simulated scenes), and those
    points, caught between the pads, would pose as (non-antipodal) contacts."""
    part_band_m: float = 0.002
    """Rendered pixels of the part itself are kept down to this height over the table (not
    ``table_band_m``): a pan's base or a handle lying flat is mostly within 8 mm of it, and
    without those points the hands sank through it to the table."""
    min_elevation_deg: float = 10.0
    """Views from below this elevation over the table are not used (they graze it)."""
    pad_sweep_weight: float = 1.0
    """Score weight of the pads' sweeps being clear of non-part Gaussians (0 = off; see
    ``grasp.pad_sweep``): the hand's score becomes the weighted mean of the sampler's terms
    and ``1 - min(1, m / pad_sweep_full_mass)``, m the larger of the two pads' masses, and
    the grasps are ranked again. Where a mug's handle joins the body, the body is faint
    Gaussians just outside the pads' slice; 4 of 18 top mug-handle grasps met it first on
    the true geometry, 1 of 18 with this (the same 18 scenes, so not held out)."""
    pad_sweep_full_mass: float = 2.0
    """Opacity mass in a pad's sweep at which its term reaches 0 (two opaque Gaussians)."""
    pad_sweep_sigmas: float = 1.0
    """A Gaussian counts when its centre is within this many of its largest σ of the sweep
    (0.5 σ and 2 σ kept 2 and 4 of the 4 misses above)."""
    pad_sweep_min_opacity: float = 0.005
    """Fainter Gaussians are not counted."""
    views_from: str = "ring"
    """Where the views stand: ``"ring"`` (a top view and a 60° ring round the part, whatever
    cameras are given) or ``"cameras"`` (the given scan cameras, farthest apart). Measured on
    three built simulated tabletops (static bench, 21 executed top grasps): "ring" lifted
    17/21 and "cameras" 12/21. The wrist scan sees a part from one side of the table, and
    its views leave the far side of a handle out of the cloud: widths came out short and
    hands sat on the near edge; the Gaussians render the far side well enough from a ring."""

    def __post_init__(self) -> None:
        if self.views < 1:
            raise ValueError(f"SurfaceConfig.views must be >= 1, got {self.views}")
        if self.resolution_px < 8:
            raise ValueError(f"SurfaceConfig.resolution_px must be >= 8, got {self.resolution_px}")
        if self.dense_margin_m < 0:
            raise ValueError(
                f"SurfaceConfig.dense_margin_m must be >= 0, got {self.dense_margin_m}"
            )
        if not 0.0 < self.min_alpha < 1.0:
            raise ValueError(f"SurfaceConfig.min_alpha must be in (0, 1), got {self.min_alpha}")
        if self.pad_sweep_weight < 0 or self.pad_sweep_full_mass <= 0:
            raise ValueError(
                "SurfaceConfig.pad_sweep_weight must be >= 0 and pad_sweep_full_mass > 0, got "
                f"{self.pad_sweep_weight}, {self.pad_sweep_full_mass}"
            )
        if self.views_from not in ("ring", "cameras"):
            raise ValueError(
                f"SurfaceConfig.views_from must be 'ring' or 'cameras', got {self.views_from!r}"
            )


# Sampler settings for rendered Gaussian surfaces (measured on 8 built simulated scenes):
# their normals are off by ~30-50° (median, small parts) from the true ones and their
# shapes rounded by a few mm, so the 20° cone of dense clouds rejects nearly every hand. A
# 40° cone (friction coefficient 0.84), hands whose closing region is mostly (50 %) the
# part, and, where nothing passes even that cone, the best-aligned hands on the part
# flagged ``antipodal=False``, keep the top grasp on the asked part (see the grasp bench's
# ``--scene`` rows). 150 samples: the surface is smooth; 100 lost a mug handle of 8. 8 mm
# free beside the object at full opening (at most 64 mm of the hand's 80 mm between the
# pads): across a mug's mouth the hands see its inner wall, up to ~9 mm inside the outer
# one (the fingers stopped at 74-78 mm where the surface said 68-70 mm), so the widest
# hands close on the whole mug with no travel left. Of the 30 kept bench arrangements, the
# six whose top mug grasp went across the body (64-70 mm) held 3; the other 24 held all.
# (5 mm, the earlier value, was set when those grasps measured ~74 mm and landed on the rim.)
SCENE_GRASP_CONFIG = replace(
    GraspConfig(),
    friction_deg=40.0,
    non_antipodal_fallback=True,
    num_samples=150,
    min_part_fraction=0.5,
    min_contact_part_fraction=0.5,
    open_clearance_m=0.008,
    weight_purity=0.5,
)
