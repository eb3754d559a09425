"""``GraspConfig``: every knob of the grasp sampler, with a documented default."""

from __future__ import annotations

from dataclasses import dataclass, field

from grasp.gripper import FRANKA_HAND, GripperConfig


@dataclass(frozen=True)
class GraspConfig:
    """GPG-style antipodal sampling on Gaussians (PAPER.md §7); defaults from the released
    code's GPD settings where it has one, else measured on the GPD mug cloud."""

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
    workspace_min: tuple[float, float, float] | None = None
    """Optional lower corner of the box the grasp centre must lie in (world)."""
    workspace_max: tuple[float, float, float] | None = None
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
        if (self.workspace_min is None) != (self.workspace_max is None):
            raise ValueError("GraspConfig.workspace_min and workspace_max go together")
