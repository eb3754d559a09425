"""The real feature source: dense CLIP features (MaskCLIP) pooled in SAM-family masks.

MaskCLIP (Zhou et al., 2022), as the released GraspSplats / F3RM code runs it: in the last
transformer block the query-key attention is skipped, so each patch token keeps its own
*value* embedding, ``x + out_proj(v_proj(ln_1(x)))``, then the block's MLP, the final layer
norm and the visual projection put every patch token into the joint image-text space. Done
here on ``transformers``' ``CLIPVisionModel`` (no torchvision, no open_clip needed).

Hierarchy (paper §3.2): object level = masked average pooling of the normalised dense
features of the whole image inside each mask; part level = each mask's box cropped, resized
to ``crop_size``², through MaskCLIP in batches, pasted back into the box, overlaps averaged;
cells no mask (box) covers are invalid.

Weights: a local folder (or the user's Hugging Face cache) holding either the OpenCLIP
release (``open_clip_config.json`` + ``open_clip_model.safetensors`` or
``open_clip_pytorch_model.bin``, converted on load) or a ``transformers`` CLIP
(``config.json`` + ``model.safetensors``), plus the CLIP BPE tokenizer files. Default:
OpenCLIP ViT-B/16 (laion2b_s34b_b88k); ViT-L/14@336 via ``weights=``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Frame
from splat.features.protocols import ReferenceFeatures
from splat.features.sam_masks import Mask, MaskGenerator
from splat.features.sim_labels import coarse_size

DEFAULT_REPO = "laion/CLIP-ViT-B-16-laion2B-s34B-b88K"
LARGE_REPO = "laion/CLIP-ViT-L-14-336-laion2B-s32B-b82K"  # hypothetical name; pass weights=
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
OPENCLIP_WEIGHTS = ("open_clip_model.safetensors", "open_clip_pytorch_model.bin")
HF_WEIGHTS = ("model.safetensors", "pytorch_model.bin")
TOKENIZER_FILES = ("vocab.json", "merges.txt")


# --- the MaskCLIP trick -----------------------------------------------------------------


def preprocess(
    rgb: torch.Tensor,  # [B,3,H,W] float in [0,1]
    size: tuple[int, int],  # (h, w) in pixels, multiples of the patch size
) -> torch.Tensor:  # -> [B,3,h,w] CLIP-normalised
    """Resize (bicubic, antialiased) and normalise with CLIP's mean / std."""
    x = F.interpolate(rgb, size=size, mode="bicubic", align_corners=False, antialias=True)
    mean = torch.tensor(CLIP_MEAN, device=x.device).view(1, 3, 1, 1)
    std = torch.tensor(CLIP_STD, device=x.device).view(1, 3, 1, 1)
    return (x.clamp(0, 1) - mean) / std


@torch.no_grad()
def maskclip_dense(
    vision: torch.nn.Module,  # transformers CLIPVisionModel
    projection: torch.nn.Module,  # visual projection (Linear hidden -> P, no bias)
    pixels: torch.Tensor,  # [B,3,h,w] CLIP-normalised, h and w multiples of the patch size
) -> torch.Tensor:  # -> [B,gh,gw,P] unit vectors
    """Dense patch features in the joint space (module docstring)."""
    patch = int(vision.config.patch_size)
    B, _, h, w = pixels.shape
    if h % patch or w % patch:
        raise ValueError(f"maskclip: input {h}x{w} is not a multiple of the patch size {patch}")
    square = h == w == int(vision.config.image_size)
    x = vision.embeddings(pixels, interpolate_pos_encoding=not square)  # [B,1+L,W]
    x = vision.pre_layrnorm(x)
    layers = vision.encoder.layers
    for layer in layers[:-1]:
        x = layer(x, None)
        x = x[0] if isinstance(x, tuple) else x
    last = layers[-1]
    v = last.self_attn.out_proj(last.self_attn.v_proj(last.layer_norm1(x)))
    x = x + v  # value path only: each token "attends" to itself
    x = x + last.mlp(last.layer_norm2(x))
    x = vision.post_layernorm(x[:, 1:])  # drop the class token
    f = projection(x)
    return F.normalize(f, dim=-1).reshape(B, h // patch, w // patch, -1)


# --- weights ------------------------------------------------------------------------------


def hf_cache_dir(repo: str) -> Path | None:
    """The newest snapshot folder of ``repo`` in the user's Hugging Face cache, if any."""
    base = os.environ.get("HF_HUB_CACHE") or os.environ.get("HUGGINGFACE_HUB_CACHE")
    if base is None:
        home = os.environ.get("HF_HOME") or Path.home() / ".cache" / "huggingface"
        base = Path(home) / "hub"
    snaps = Path(base) / f"models--{repo.replace('/', '--')}" / "snapshots"
    if not snaps.is_dir():
        return None
    found = sorted(snaps.iterdir(), key=lambda p: p.stat().st_mtime)
    return found[-1] if found else None


def resolve_weights(weights: str | os.PathLike[str] | None) -> Path:
    """The CLIP weights folder; RuntimeError naming the missing file and how to get it."""
    how = (
        f"download {DEFAULT_REPO} on a machine with internet (`huggingface-cli download "
        f"{DEFAULT_REPO}`) and copy the snapshot folder here, then pass its path "
        "(--clip-weights / MaskCLIPConfig.weights)"
    )
    if weights is None:
        path = hf_cache_dir(DEFAULT_REPO)
        if path is None:
            raise RuntimeError(
                f"maskclip: no CLIP weights: {DEFAULT_REPO} is not in the Hugging Face cache "
                f"(missing file {OPENCLIP_WEIGHTS[0]}); {how}"
            )
    else:
        path = Path(weights)
        if not path.is_dir():
            raise RuntimeError(f"maskclip: weights folder {path} does not exist; {how}")
    has_openclip = (path / "open_clip_config.json").exists() and any(
        (path / f).exists() for f in OPENCLIP_WEIGHTS
    )
    has_hf = (path / "config.json").exists() and any((path / f).exists() for f in HF_WEIGHTS)
    if not (has_openclip or has_hf):
        missing = (
            OPENCLIP_WEIGHTS[0]
            if (path / "open_clip_config.json").exists()
            else (HF_WEIGHTS[0] if (path / "config.json").exists() else "open_clip_config.json")
        )
        raise RuntimeError(
            f"maskclip: {path} has no CLIP weights (missing file {path / missing}); expected "
            f"open_clip_config.json + {' or '.join(OPENCLIP_WEIGHTS)}, or config.json + "
            f"{' or '.join(HF_WEIGHTS)}; {how}"
        )
    missing_tok = [f for f in TOKENIZER_FILES if not (path / f).exists()]
    if missing_tok and not (path / "tokenizer.json").exists():
        raise RuntimeError(
            f"maskclip: {path} lacks the CLIP tokenizer (missing file {path / missing_tok[0]}); "
            f"copy vocab.json and merges.txt of any CLIP model (e.g. openai/clip-vit-base-patch16) "
            "into it"
        )
    return path


def openclip_config_to_hf(cfg: dict[str, Any]) -> Any:
    """A transformers ``CLIPConfig`` for an OpenCLIP ``open_clip_config.json``."""
    from transformers import CLIPConfig

    m = cfg.get("model_cfg", cfg)
    v, t = m["vision_cfg"], m["text_cfg"]
    act = "quick_gelu" if m.get("quick_gelu") else "gelu"
    vw = int(v["width"])
    tw = int(t.get("width", 512))
    return CLIPConfig(
        projection_dim=int(m["embed_dim"]),
        vision_config={
            "hidden_size": vw,
            "intermediate_size": int(vw * v.get("mlp_ratio", 4.0)),
            "num_hidden_layers": int(v["layers"]),
            "num_attention_heads": vw // int(v.get("head_width", 64)),
            "image_size": int(v["image_size"]),
            "patch_size": int(v["patch_size"]),
            "hidden_act": act,
            "layer_norm_eps": 1e-5,
        },
        text_config={
            "hidden_size": tw,
            "intermediate_size": int(tw * t.get("mlp_ratio", 4.0)),
            "num_hidden_layers": int(t.get("layers", 12)),
            "num_attention_heads": int(t.get("heads", 8)),
            "max_position_embeddings": int(t.get("context_length", 77)),
            "vocab_size": int(t.get("vocab_size", 49408)),
            "hidden_act": act,
            "layer_norm_eps": 1e-5,
        },
    )


def _tower(prefix_oc: str, prefix_hf: str, sd: dict[str, torch.Tensor], out: dict) -> None:
    """Transformer blocks of one tower, OpenCLIP -> transformers names (in place)."""
    i = 0
    while f"{prefix_oc}.{i}.ln_1.weight" in sd:
        a, b = f"{prefix_oc}.{i}", f"{prefix_hf}.{i}"
        for oc, hf in (
            ("ln_1", "layer_norm1"),
            ("ln_2", "layer_norm2"),
            ("attn.out_proj", "self_attn.out_proj"),
            ("mlp.c_fc", "mlp.fc1"),
            ("mlp.c_proj", "mlp.fc2"),
        ):
            out[f"{b}.{hf}.weight"] = sd[f"{a}.{oc}.weight"]
            out[f"{b}.{hf}.bias"] = sd[f"{a}.{oc}.bias"]
        qw, kw, vw = sd[f"{a}.attn.in_proj_weight"].chunk(3)
        qb, kb, vb = sd[f"{a}.attn.in_proj_bias"].chunk(3)
        for n, w_, b_ in (("q", qw, qb), ("k", kw, kb), ("v", vw, vb)):
            out[f"{b}.self_attn.{n}_proj.weight"] = w_
            out[f"{b}.self_attn.{n}_proj.bias"] = b_
        i += 1


def openclip_to_hf_state_dict(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """An OpenCLIP ViT CLIP state dict renamed for transformers' ``CLIPModel``."""
    out: dict[str, torch.Tensor] = {
        "vision_model.embeddings.class_embedding": sd["visual.class_embedding"],
        "vision_model.embeddings.position_embedding.weight": sd["visual.positional_embedding"],
        "vision_model.embeddings.patch_embedding.weight": sd["visual.conv1.weight"],
        "vision_model.pre_layrnorm.weight": sd["visual.ln_pre.weight"],
        "vision_model.pre_layrnorm.bias": sd["visual.ln_pre.bias"],
        "vision_model.post_layernorm.weight": sd["visual.ln_post.weight"],
        "vision_model.post_layernorm.bias": sd["visual.ln_post.bias"],
        "visual_projection.weight": sd["visual.proj"].T.contiguous(),
        "text_model.embeddings.token_embedding.weight": sd["token_embedding.weight"],
        "text_model.embeddings.position_embedding.weight": sd["positional_embedding"],
        "text_model.final_layer_norm.weight": sd["ln_final.weight"],
        "text_model.final_layer_norm.bias": sd["ln_final.bias"],
        "text_projection.weight": sd["text_projection"].T.contiguous(),
        "logit_scale": sd["logit_scale"],
    }
    _tower("visual.transformer.resblocks", "vision_model.encoder.layers", sd, out)
    _tower("transformer.resblocks", "text_model.encoder.layers", sd, out)
    return out


def load_clip(path: Path) -> Any:
    """A transformers ``CLIPModel`` (eval mode) from a folder ``resolve_weights`` accepted."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import transformers
    from transformers import CLIPModel

    transformers.utils.logging.disable_progress_bar()
    transformers.utils.logging.set_verbosity_error()
    if (path / "config.json").exists() and any((path / f).exists() for f in HF_WEIGHTS):
        return CLIPModel.from_pretrained(path, local_files_only=True).eval()
    cfg = openclip_config_to_hf(json.loads((path / "open_clip_config.json").read_text()))
    model = CLIPModel(cfg)
    st = path / OPENCLIP_WEIGHTS[0]
    if st.exists():
        from safetensors.torch import load_file

        sd = load_file(str(st))
    else:
        sd = torch.load(path / OPENCLIP_WEIGHTS[1], map_location="cpu", weights_only=True)
    missing, _unexpected = model.load_state_dict(openclip_to_hf_state_dict(sd), strict=False)
    missing = [k for k in missing if not k.endswith("position_ids")]
    if missing:
        raise RuntimeError(f"maskclip: {path}: weights lack {missing[:5]} (not an OpenCLIP ViT?)")
    return model.eval()


# --- text -------------------------------------------------------------------------------------


class CLIPTextEncoder:
    """:class:`~splat.features.protocols.TextEncoder` of a CLIP model (memoised)."""

    def __init__(self, model: Any, tokenizer: Any, name: str, template: str = "{}") -> None:
        self.model, self.tokenizer, self.template = model, tokenizer, template
        self.name = name
        self.dim = int(model.config.projection_dim)
        self._memo: dict[str, torch.Tensor] = {}

    @staticmethod
    def from_pretrained(weights: str | os.PathLike[str] | None = None) -> CLIPTextEncoder:
        path = resolve_weights(weights)
        from transformers import CLIPTokenizerFast

        return CLIPTextEncoder(
            load_clip(path), CLIPTokenizerFast.from_pretrained(path), f"CLIP {path.name}"
        )

    @torch.no_grad()
    def encode(self, texts: list[str]) -> torch.Tensor:  # -> [n,P]
        todo = [t for t in dict.fromkeys(texts) if t not in self._memo]
        if todo:
            prompts = [self.template.format(t) for t in todo]
            tok = self.tokenizer(
                prompts,
                padding="max_length",
                truncation=True,
                max_length=self.model.config.text_config.max_position_embeddings,
                return_tensors="pt",
            )
            out = self.model.text_model(
                input_ids=tok["input_ids"], attention_mask=tok["attention_mask"]
            )
            emb = F.normalize(self.model.text_projection(out.pooler_output), dim=-1)
            for t, e in zip(todo, emb):
                self._memo[t] = e.float()
        if not texts:
            return torch.zeros(0, self.dim)
        return torch.stack([self._memo[t] for t in texts])


# --- the feature source ------------------------------------------------------------------


@dataclass(frozen=True)
class MaskCLIPConfig:
    """Configuration of :class:`MaskCLIPFeatures`."""

    weights: str | None = None
    """CLIP weights folder; None = the Hugging Face cache's OpenCLIP ViT-B/16."""
    image_width: int = 448
    """Width [px] the whole image is resized to for the object level (height keeps the
    aspect, both rounded to the patch size)."""
    crop_size: int = 224
    """Part-level crops are resized to this square (paper: 224²)."""
    batch_size: int = 16
    """Crops per MaskCLIP forward pass."""
    patch_px: int = 14
    """Cell edge [px] of the output maps (about 1/14 of the image, like the sim backend)."""
    min_mask_fraction: float = 0.5
    """A cell belongs to a mask when at least this fraction of its pixels do."""
    min_box_px: int = 8
    """Boxes thinner than this [px] are skipped at the part level (nothing to crop)."""


def mask_fractions(masks: Sequence[Mask], size: tuple[int, int]) -> torch.Tensor:
    """Area fraction [M,h,w] of every cell of an ``size`` grid covered by each mask."""
    if not masks:
        return torch.zeros(0, *size)
    m = torch.from_numpy(np.stack([k.segmentation for k in masks])).float()[:, None]
    return F.adaptive_avg_pool2d(m, size)[:, 0]


def masked_average(
    dense: torch.Tensor,  # [h,w,P] unit vectors
    inside: torch.Tensor,  # [M,h,w] bool
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-mask mean of the features inside it, normalised, spread back over its cells and
    averaged where masks overlap: (map [h,w,P], valid [h,w] bool)."""
    h, w, P = dense.shape
    if inside.shape[0] == 0:
        return torch.zeros(h, w, P), torch.zeros(h, w, dtype=torch.bool)
    m = inside.float().reshape(inside.shape[0], -1)  # [M,hw]
    count = m.sum(1, keepdim=True)
    pooled = F.normalize((m @ dense.reshape(-1, P)) / count.clamp(min=1), dim=-1)  # [M,P]
    pooled = pooled * (count > 0).float()
    cover = m.sum(0)  # [hw]
    out = (m.T @ pooled) / cover.clamp(min=1)[:, None]
    return out.reshape(h, w, P), (cover > 0).reshape(h, w)


def paste_boxes(
    crops: torch.Tensor,  # [M,g,g,P] features of each box's crop
    boxes: Sequence[tuple[float, float, float, float]],  # x0,y0,x1,y1 in cell units
    size: tuple[int, int],  # (h, w)
) -> tuple[torch.Tensor, torch.Tensor]:
    """Resize each crop's features onto its box (cells whose centre lies inside), average
    overlaps: (map [h,w,P], valid [h,w] bool; cells under no box are invalid)."""
    h, w = size
    P = crops.shape[-1]
    acc = torch.zeros(h, w, P)
    cnt = torch.zeros(h, w)
    for f, (x0, y0, x1, y1) in zip(crops, boxes):
        c0, c1 = max(0, int(np.ceil(x0 - 0.5))), min(w, int(np.ceil(x1 - 0.5)))
        r0, r1 = max(0, int(np.ceil(y0 - 0.5))), min(h, int(np.ceil(y1 - 0.5)))
        if c1 <= c0 or r1 <= r0:
            continue
        # Sample the crop's grid at the cell centres that fall inside the box.
        ys = (torch.arange(r0, r1) + 0.5 - y0) / (y1 - y0) * 2 - 1
        xs = (torch.arange(c0, c1) + 0.5 - x0) / (x1 - x0) * 2 - 1
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1)[None].float()
        g = F.grid_sample(
            f.permute(2, 0, 1)[None].float(),
            grid,
            mode="bilinear",
            padding_mode="border",
            align_corners=False,
        )[0].permute(1, 2, 0)
        acc[r0:r1, c0:c1] += g
        cnt[r0:r1, c0:c1] += 1
    valid = cnt > 0
    return acc / cnt.clamp(min=1)[..., None], valid


class MaskCLIPFeatures:
    """:class:`~splat.features.protocols.FeatureSource`: MaskCLIP + SAM-family masks."""

    def __init__(
        self,
        model: Any,  # transformers CLIPModel
        masks: MaskGenerator,
        config: MaskCLIPConfig = MaskCLIPConfig(),
        text: CLIPTextEncoder | None = None,
        model_name: str = "CLIP",
    ) -> None:
        self.model, self.masks, self.config = model, masks, config
        self.dim = int(model.config.projection_dim)
        self.patch = int(model.config.vision_config.patch_size)
        self._text = text
        self.model_name = model_name
        self.name = f"maskclip ({model_name}) + {masks.name} masks"

    @staticmethod
    def from_pretrained(
        weights: str | None = None,
        mask_backend: str = "mobile_sam",
        mask_checkpoint: str | None = None,
        config: MaskCLIPConfig | None = None,
        device: str = "cpu",
    ) -> MaskCLIPFeatures:
        """Load CLIP weights and a SAM-family generator (RuntimeError names what is missing)."""
        from transformers import CLIPTokenizerFast

        from splat.features.sam_masks import load_mask_generator

        cfg = config or MaskCLIPConfig(weights=weights)
        path = resolve_weights(cfg.weights if cfg.weights is not None else weights)
        masks = load_mask_generator(mask_backend, mask_checkpoint, device)
        model = load_clip(path).to(device)
        text = CLIPTextEncoder(model, CLIPTokenizerFast.from_pretrained(path), f"CLIP {path.name}")
        return MaskCLIPFeatures(model, masks, cfg, text, path.name)

    def cache_key(self) -> str:
        return f"maskclip/v1/{self.model_name}/{self.masks.name}/{json.dumps(asdict(self.config))}"

    def metadata(self) -> dict[str, Any]:
        return {"backend": "maskclip", "weights": self.config.weights, "model": self.model_name}

    def text_encoder(self) -> CLIPTextEncoder:
        if self._text is None:
            raise RuntimeError("maskclip: no text encoder attached (construct with text=...)")
        return self._text

    def _dense(self, pixels: torch.Tensor) -> torch.Tensor:  # [B,3,h,w] -> [B,gh,gw,P]
        out = []
        dev = next(self.model.parameters()).device
        for s in range(0, pixels.shape[0], self.config.batch_size):
            out.append(
                maskclip_dense(
                    self.model.vision_model,
                    self.model.visual_projection,
                    pixels[s : s + self.config.batch_size].to(dev),
                ).cpu()
            )
        return torch.cat(out) if out else torch.zeros(0, 1, 1, self.dim)

    def compute(self, frame: Frame) -> ReferenceFeatures:
        c = self.config
        H, W = frame.height, frame.width
        size = coarse_size(H, W, c.patch_px)
        rgb = torch.from_numpy(np.ascontiguousarray(frame.rgb)).float().div(255).permute(2, 0, 1)
        masks = [m for m in self.masks.generate(frame.rgb) if m.segmentation.any()]
        # Object level: the whole image, dense features resized to the output grid.
        pw = max(self.patch, round(c.image_width / self.patch) * self.patch)
        ph = max(self.patch, round(c.image_width * H / W / self.patch) * self.patch)
        dense = self._dense(preprocess(rgb[None], (ph, pw)))[0]  # [gh,gw,P]
        dense = F.interpolate(
            dense.permute(2, 0, 1)[None], size=size, mode="bilinear", align_corners=False
        )[0].permute(1, 2, 0)
        dense = F.normalize(dense, dim=-1)
        inside = mask_fractions(masks, size) >= c.min_mask_fraction
        om, ov = masked_average(dense, inside)
        # Part level: every box crop through MaskCLIP at crop_size², pasted back.
        crops, boxes = [], []
        sy, sx = size[0] / H, size[1] / W
        for m in masks:
            x0, y0, x1, y1 = m.bbox
            if x1 - x0 < c.min_box_px or y1 - y0 < c.min_box_px:
                continue
            crop = rgb[None, :, y0:y1, x0:x1]
            crops.append(preprocess(crop, (c.crop_size, c.crop_size))[0])
            boxes.append((x0 * sx, y0 * sy, x1 * sx, y1 * sy))
        if crops:
            pm, pv = paste_boxes(self._dense(torch.stack(crops)), boxes, size)
        else:
            pm, pv = torch.zeros_like(om), torch.zeros(size, dtype=torch.bool)
        return ReferenceFeatures(object_map=om, object_valid=ov, part_map=pm, part_valid=pv)
