"""The simulator-label feature source: ground-truth names embedded by a real text model.

A stand-in for a vision-language model on scenes where ground truth exists (simulated
data): each pixel's object name ("mug") and part name ("handle", or "mug handle") are
embedded by all-MiniLM-L6-v2 and area-averaged over ``patch_px``-pixel cells (about 1/14 of
the image, like CLIP ViT patches), so the distillation has to sharpen coarse 2-D features
into 3-D as it would with CLIP; mixed cells at boundaries are averages, exactly the blur a
patch feature has. It never pretends to be CLIP: its name says what it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Frame, Labels
from splat.features.protocols import ReferenceFeatures, TextEncoder


@dataclass(frozen=True)
class SimLabelConfig:
    """Configuration of :class:`SimLabelFeatures`."""

    patch_px: int = 14
    """Cell edge [px] of the coarse maps (CLIP ViT-B/16 on a 224² crop: 16; ViT-L/14: 14)."""
    part_text: str = "part"
    """How a part is named: ``"part"`` ("handle") or ``"object part"`` ("mug handle")."""
    invalid_objects: tuple[str, ...] = ("background",)
    """Objects whose pixels carry no feature (the simulator's "nothing here"). The robot is
    kept as "robot" so that its Gaussians are pushed away from the objects' words."""
    min_valid_fraction: float = 0.5
    """A cell is valid when at least this fraction of its pixels is valid."""

    def __post_init__(self) -> None:
        if self.patch_px < 1:
            raise ValueError(f"SimLabelConfig: patch_px must be >= 1, got {self.patch_px}")
        if self.part_text not in ("part", "object part"):
            raise ValueError(
                f"SimLabelConfig: part_text must be 'part' or 'object part', got {self.part_text!r}"
            )
        if not 0 < self.min_valid_fraction <= 1:
            raise ValueError("SimLabelConfig: min_valid_fraction must be in (0, 1]")


def coarse_size(height: int, width: int, patch_px: int) -> tuple[int, int]:
    """(h, w) of the coarse maps of an ``height x width`` image."""
    return max(1, round(height / patch_px)), max(1, round(width / patch_px))


def part_text(part_name: str, style: str) -> str:
    """The words for a simulator part name ("mug/handle" -> "handle" or "mug handle")."""
    obj, _, part = part_name.partition("/")
    if not part:
        return obj
    return part if style == "part" else f"{obj} {part}"


def pool_label_embeddings(
    ids: torch.Tensor,  # [H,W] int64, indices into table
    table: torch.Tensor,  # [K,C] embeddings per id
    valid_ids: torch.Tensor,  # [K] bool: ids that carry a feature
    size: tuple[int, int],  # (h, w)
    min_valid_fraction: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Area-average of the per-pixel embeddings ``table[ids]`` over valid pixels, at
    ``size``: (features [h,w,C], valid [h,w] bool). Pools id fractions, not C-dim pixels,
    so the cost is K maps instead of C."""
    K = table.shape[0]
    if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= K):
        raise ValueError(f"sim-labels: label ids outside [0, {K}) (names and ids disagree)")
    onehot = F.one_hot(ids, K).permute(2, 0, 1).float()[None]  # [1,K,H,W]
    frac = F.adaptive_avg_pool2d(onehot, size)[0].permute(1, 2, 0)  # [h,w,K]
    frac = frac * valid_ids.float()
    total = frac.sum(-1)  # [h,w] fraction of valid pixels
    feats = (frac @ table) / total.clamp(min=1e-6)[..., None]
    valid = total >= min_valid_fraction - 1e-6
    return torch.where(valid[..., None], feats, torch.zeros_like(feats)), valid


class SimLabelFeatures:
    """:class:`~splat.features.protocols.FeatureSource` over simulator labels."""

    def __init__(
        self, config: SimLabelConfig = SimLabelConfig(), encoder: TextEncoder | None = None
    ) -> None:
        if encoder is None:
            from splat.features.text_minilm import cached_minilm

            encoder = cached_minilm()
        self.config = config
        self.encoder = encoder
        self.dim = int(encoder.dim)
        self.name = f"sim-labels (ground-truth names embedded by {encoder.name})"

    def cache_key(self) -> str:
        c = self.config
        return (
            f"sim-labels/v1/{self.encoder.name}/patch{c.patch_px}/{c.part_text}/"
            f"invalid={','.join(c.invalid_objects)}/min{c.min_valid_fraction}"
        )

    def text_encoder(self) -> TextEncoder:
        return self.encoder

    def metadata(self) -> dict:
        """Backend facts a scene stores (see :func:`splat.features.features_metadata`)."""
        c = self.config
        return {"backend": "sim", "patch_px": c.patch_px, "part_text": c.part_text}

    def compute(self, frame: Frame) -> ReferenceFeatures:
        labels = frame.labels
        if labels is None:
            raise ValueError(
                "sim-labels: this frame has no simulator labels; build simulated data sets "
                "with `graspsplats capture`, or use --features maskclip (real data) or none"
            )
        return self.compute_labels(labels)

    def compute_labels(self, labels: Labels) -> ReferenceFeatures:
        c = self.config
        H, W = labels.object_ids.shape
        size = coarse_size(H, W, c.patch_px)
        obj_names = list(labels.object_names)
        part_objs = [p.partition("/")[0] for p in labels.part_names]
        obj_valid = torch.tensor([n not in c.invalid_objects for n in obj_names])
        part_valid = torch.tensor(
            [i > 0 and o not in c.invalid_objects for i, o in enumerate(part_objs)]
        )
        obj_valid[0] = False  # id 0 is "background" by the Labels contract
        obj_table = self.encoder.encode(obj_names).float()
        part_table = self.encoder.encode(
            [part_text(p, c.part_text) for p in labels.part_names]
        ).float()
        oid = torch.from_numpy(labels.object_ids.astype("int64"))
        pid = torch.from_numpy(labels.part_ids.astype("int64"))
        om, ov = pool_label_embeddings(oid, obj_table, obj_valid, size, c.min_valid_fraction)
        pm, pv = pool_label_embeddings(pid, part_table, part_valid, size, c.min_valid_fraction)
        return ReferenceFeatures(object_map=om, object_valid=ov, part_map=pm, part_valid=pv)
