"""Reference features: MiniLM text encoder, sim-label backend, disk cache, MaskCLIP."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from robot_io.frame import Frame, Labels
from splat.features.cache import FeatureCache, frame_key
from splat.features.maskclip import (
    MaskCLIPConfig,
    MaskCLIPFeatures,
    load_clip,
    maskclip_dense,
    masked_average,
    openclip_to_hf_state_dict,
    paste_boxes,
    resolve_weights,
)
from splat.features.protocols import FeatureSource, ReferenceFeatures, TextEncoder
from splat.features.sam_masks import Mask, load_mask_generator
from splat.features.sim_labels import SimLabelConfig, SimLabelFeatures, part_text
from tests.splat.feature_fakes import HashTextEncoder, labelled


def tiny_frame(H: int = 56, W: int = 84, seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    return Frame(
        rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
        depth=np.ones((H, W), np.float32),
        K=np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]]),
        T_world_cam=np.eye(4),
    )


# --- MiniLM --------------------------------------------------------------------------------


@pytest.mark.slow
def test_minilm_offline_unit_vectors_and_semantics(monkeypatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from splat.features.text_minilm import cached_minilm

    enc = cached_minilm()
    assert isinstance(enc, TextEncoder) and enc.dim == 384
    v = enc.encode(["mug", "cup", "screwdriver"])
    assert v.shape == (3, 384)
    assert torch.allclose(v.norm(dim=-1), torch.ones(3), atol=1e-5)
    assert float(v[0] @ v[1]) > float(v[0] @ v[2]) + 0.2  # mug ~ cup, not ~ screwdriver
    assert torch.equal(enc.encode(["mug"])[0], v[0])  # memoised


# --- sim labels -----------------------------------------------------------------------------


def test_sim_labels_shapes_resolution_validity() -> None:
    enc = HashTextEncoder(16)
    src = SimLabelFeatures(SimLabelConfig(patch_px=14), encoder=enc)
    assert isinstance(src, FeatureSource)
    assert src.name == "sim-labels (ground-truth names embedded by hash-encoder)"
    f = labelled(tiny_frame(), split_u=42)
    # A background strip at the top: invalid.
    obj = f.labels.object_ids.copy()
    obj[:14] = 0
    part = f.labels.part_ids.copy()
    part[:14] = 0
    f = Frame(
        **{**f.__dict__, "labels": Labels(obj, part, f.labels.object_names, f.labels.part_names)}
    )
    r = src.compute(f)
    assert r.size == (4, 6) and r.dim == 16  # 56/14 x 84/14
    assert not r.object_valid[0].any() and r.object_valid[1:].all()
    mug, table = enc.encode(["mug", "table"])
    assert torch.allclose(r.object_map[2, 0], mug, atol=1e-5)
    assert torch.allclose(r.object_map[2, 5], table, atol=1e-5)
    handle, body = enc.encode(["handle", "body"])
    assert torch.allclose(r.part_map[3, 1], handle, atol=1e-5)
    assert torch.allclose(r.part_map[1, 1], body, atol=1e-5)
    assert part_text("mug/handle", "object part") == "mug handle"
    with pytest.raises(ValueError, match="no simulator labels"):
        src.compute(tiny_frame())


def test_sim_labels_boundary_cells_are_averages() -> None:
    enc = HashTextEncoder(8)
    src = SimLabelFeatures(SimLabelConfig(patch_px=14), encoder=enc)
    f = labelled(tiny_frame(28, 28), split_u=7)  # cell 0 of each row: half mug, half table
    r = src.compute(f)
    mug, table = enc.encode(["mug", "table"])
    assert torch.allclose(r.object_map[0, 0], (mug + table) / 2, atol=1e-5)


def test_cache_hit_on_second_call(tmp_path) -> None:
    enc = HashTextEncoder(8)
    src = SimLabelFeatures(encoder=enc)
    frames = [labelled(tiny_frame(seed=s)) for s in range(3)]
    seen = []
    c1 = FeatureCache(tmp_path)
    a = c1.get(src, frames, progress=lambda s, d, t: seen.append((s, d, t)))
    assert (c1.hits, c1.misses) == (0, 3) and seen[-1] == ("features", 3, 3)
    assert len(list(tmp_path.glob("*.npz"))) == 3
    c2 = FeatureCache(tmp_path)
    b = c2.get(src, frames)
    assert (c2.hits, c2.misses) == (3, 0)
    for x, y in zip(a, b):
        assert torch.equal(x.object_map, y.object_map) and torch.equal(x.part_valid, y.part_valid)
    # Another backend configuration is another key.
    other = SimLabelFeatures(SimLabelConfig(patch_px=7), encoder=enc)
    assert frame_key(frames[0], other.cache_key()) != frame_key(frames[0], src.cache_key())
    # A damaged entry is recomputed.
    next(tmp_path.glob("*.npz")).write_bytes(b"junk")
    c3 = FeatureCache(tmp_path)
    c3.get(src, frames)
    assert (c3.hits, c3.misses) == (2, 1)


# --- MaskCLIP with a tiny random CLIP -----------------------------------------------------


def tiny_clip(seed: int = 0):
    from transformers import CLIPConfig, CLIPModel

    torch.manual_seed(seed)
    cfg = CLIPConfig(
        projection_dim=8,
        vision_config=dict(
            hidden_size=16,
            intermediate_size=32,
            num_hidden_layers=2,
            num_attention_heads=2,
            image_size=32,
            patch_size=8,
        ),
        text_config=dict(
            hidden_size=16,
            intermediate_size=32,
            num_hidden_layers=2,
            num_attention_heads=2,
            vocab_size=64,
            max_position_embeddings=16,
            bos_token_id=62,
            eos_token_id=63,
            pad_token_id=1,
        ),
    )
    return CLIPModel(cfg).eval()


class FakeMasks:
    name = "fake"

    def __init__(self, boxes):
        self.boxes = boxes  # x0,y0,x1,y1

    def generate(self, rgb):
        H, W = rgb.shape[:2]
        out = []
        for x0, y0, x1, y1 in self.boxes:
            m = np.zeros((H, W), bool)
            m[y0:y1, x0:x1] = True
            out.append(Mask.from_segmentation(m))
        return out


def test_maskclip_dense_shapes_unit_and_value_path() -> None:
    m = tiny_clip()
    px = torch.randn(2, 3, 32, 48)
    d = maskclip_dense(m.vision_model, m.visual_projection, px)
    assert d.shape == (2, 4, 6, 8)
    assert torch.allclose(d.norm(dim=-1), torch.ones(2, 4, 6), atol=1e-5)
    # Batching does not change the result.
    d1 = maskclip_dense(m.vision_model, m.visual_projection, px[1:])
    assert torch.allclose(d[1:], d1, atol=1e-5)
    with pytest.raises(ValueError, match="multiple of the patch size"):
        maskclip_dense(m.vision_model, m.visual_projection, torch.randn(1, 3, 30, 32))


def test_masked_average_equals_manual_mean() -> None:
    dense = torch.nn.functional.normalize(torch.randn(4, 5, 8), dim=-1)
    inside = torch.zeros(2, 4, 5, dtype=torch.bool)
    inside[0, :2, :3] = True
    inside[1, 1:3, 2:5] = True  # overlaps mask 0 at cell (1, 2)
    om, ov = masked_average(dense, inside)
    p0 = torch.nn.functional.normalize(dense[:2, :3].reshape(-1, 8).mean(0), dim=0)
    p1 = torch.nn.functional.normalize(dense[1:3, 2:5].reshape(-1, 8).mean(0), dim=0)
    assert torch.allclose(om[0, 0], p0, atol=1e-5)
    assert torch.allclose(om[2, 4], p1, atol=1e-5)
    assert torch.allclose(om[1, 2], (p0 + p1) / 2, atol=1e-5)  # overlap averaged
    assert not ov[3].any() and ov[0, 0] and not ov[0, 4]


def test_paste_boxes_averages_overlaps_uncovered_invalid() -> None:
    a = torch.ones(2, 2, 3)
    b = torch.full((2, 2, 3), 3.0)
    pm, pv = paste_boxes(torch.stack([a, b]), [(0, 0, 4, 4), (2, 2, 6, 6)], (8, 8))
    assert torch.allclose(pm[0, 0], torch.ones(3)) and torch.allclose(
        pm[5, 5], torch.full((3,), 3.0)
    )
    assert torch.allclose(pm[3, 3], torch.full((3,), 2.0))  # overlap: mean of 1 and 3
    assert not pv[7].any() and not pv[:, 7].any() and pv[0, 0] and pv[5, 5]


def test_maskclip_source_pipeline_with_fake_masks() -> None:
    m = tiny_clip()
    masks = FakeMasks([(0, 0, 42, 28), (28, 14, 84, 56), (0, 0, 3, 3)])  # last: too thin
    cfg = MaskCLIPConfig(image_width=64, crop_size=32, batch_size=1, patch_px=14)
    src = MaskCLIPFeatures(m, masks, cfg)
    r = src.compute(tiny_frame())
    assert isinstance(r, ReferenceFeatures) and r.size == (4, 6) and r.dim == 8
    assert r.object_valid[0, 0] and r.object_valid[3, 5] and not r.object_valid[3, 0]
    assert r.part_valid[0, 0] and not r.part_valid[3, 0]
    assert torch.all(r.object_map[~r.object_valid] == 0)
    # Batch size does not change the features.
    r2 = MaskCLIPFeatures(m, masks, MaskCLIPConfig(image_width=64, crop_size=32, batch_size=8))
    r2 = r2.compute(tiny_frame())
    assert torch.allclose(r.part_map, r2.part_map, atol=1e-5)


def test_openclip_checkpoint_converts_and_loads(tmp_path) -> None:
    """An OpenCLIP-layout folder (made from a tiny HF CLIP by inverting the renaming) loads
    into the same model."""
    m = tiny_clip(1)
    hf = m.state_dict()
    inv = {}
    for oc_prefix, hf_prefix in (
        ("visual.transformer.resblocks", "vision_model.encoder.layers"),
        ("transformer.resblocks", "text_model.encoder.layers"),
    ):
        for i in range(2):
            a, b = f"{oc_prefix}.{i}", f"{hf_prefix}.{i}"
            for oc, h in (
                ("ln_1", "layer_norm1"),
                ("ln_2", "layer_norm2"),
                ("attn.out_proj", "self_attn.out_proj"),
                ("mlp.c_fc", "mlp.fc1"),
                ("mlp.c_proj", "mlp.fc2"),
            ):
                for s in ("weight", "bias"):
                    inv[f"{a}.{oc}.{s}"] = hf[f"{b}.{h}.{s}"]
            for s in ("weight", "bias"):
                inv[f"{a}.attn.in_proj_{s}"] = torch.cat(
                    [hf[f"{b}.self_attn.{n}_proj.{s}"] for n in "qkv"]
                )
    inv.update(
        {
            "visual.class_embedding": hf["vision_model.embeddings.class_embedding"],
            "visual.positional_embedding": hf["vision_model.embeddings.position_embedding.weight"],
            "visual.conv1.weight": hf["vision_model.embeddings.patch_embedding.weight"],
            "visual.ln_pre.weight": hf["vision_model.pre_layrnorm.weight"],
            "visual.ln_pre.bias": hf["vision_model.pre_layrnorm.bias"],
            "visual.ln_post.weight": hf["vision_model.post_layernorm.weight"],
            "visual.ln_post.bias": hf["vision_model.post_layernorm.bias"],
            "visual.proj": hf["visual_projection.weight"].T,
            "token_embedding.weight": hf["text_model.embeddings.token_embedding.weight"],
            "positional_embedding": hf["text_model.embeddings.position_embedding.weight"],
            "ln_final.weight": hf["text_model.final_layer_norm.weight"],
            "ln_final.bias": hf["text_model.final_layer_norm.bias"],
            "text_projection": hf["text_projection.weight"].T,
            "logit_scale": hf["logit_scale"],
        }
    )
    conv = openclip_to_hf_state_dict(inv)
    for k, v in conv.items():
        assert torch.equal(v, hf[k]), k
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in inv.items()}, tmp_path / "open_clip_model.safetensors")
    cfg = {
        "model_cfg": {
            "embed_dim": 8,
            "quick_gelu": True,  # the HF default activation
            "vision_cfg": {
                "image_size": 32,
                "layers": 2,
                "width": 16,
                "patch_size": 8,
                "head_width": 8,
                "mlp_ratio": 2.0,
            },
            "text_cfg": {
                "context_length": 16,
                "vocab_size": 64,
                "width": 16,
                "heads": 2,
                "layers": 2,
                "mlp_ratio": 2.0,
            },
        }
    }
    (tmp_path / "open_clip_config.json").write_text(json.dumps(cfg))
    (tmp_path / "vocab.json").write_text("{}")
    (tmp_path / "merges.txt").write_text("")
    loaded = load_clip(resolve_weights(tmp_path))
    px = torch.randn(1, 3, 32, 32)
    a = maskclip_dense(m.vision_model, m.visual_projection, px)
    b = maskclip_dense(loaded.vision_model, loaded.visual_projection, px)
    assert torch.allclose(a, b, atol=1e-5)


def test_missing_weights_error_names_the_file(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    with pytest.raises(RuntimeError, match=r"open_clip_model\.safetensors.*huggingface-cli"):
        resolve_weights(None)
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "open_clip_config.json").write_text("{}")
    with pytest.raises(RuntimeError, match=r"missing file .*open_clip_model\.safetensors"):
        resolve_weights(tmp_path / "w")
    with pytest.raises(RuntimeError, match="does not exist"):
        resolve_weights(tmp_path / "nope")
    with pytest.raises(RuntimeError, match=r"mobile_sam.*(missing|not found)"):
        load_mask_generator("mobile_sam", tmp_path)
