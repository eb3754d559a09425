"""The point-based baseline of the benchmarks (app.benches.eval.baseline_points) on a
synthetic view."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.benches.eval.baseline_points import PointBaselineConfig, PointQuery, lift_point_features
from robot_io.frame import Frame, Labels
from splat.features.lift import sample_map_bilinear
from splat.features.sim_labels import SimLabelConfig, SimLabelFeatures
from splat.ground_truth import selection_iou

VOCAB = ["background", "mug", "pan", "body", "handle", "head", "object", "things", "robot"]


class OneHotEncoder:
    """Each known word is its own axis (unknown words share the last one)."""

    name = "one-hot"
    dim = len(VOCAB) + 1

    def encode(self, texts: list[str]) -> torch.Tensor:
        out = torch.zeros(len(texts), self.dim)
        for i, t in enumerate(texts):
            out[i, VOCAB.index(t) if t in VOCAB else -1] = 1.0
        return out


def _frame(shift_m: float = 0.0, height_m: float = 1.0) -> Frame:
    """A camera ``height_m`` above the table looking down: mug on the left half (handle on the
    top rows), pan on the right half."""
    h, w = 48, 64
    K = np.array([[60.0, 0, 32.0], [0, 60.0, 24.0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = (shift_m, 0.0, height_m)
    v, u = np.mgrid[0:h, 0:w]
    obj = np.where(u < 32, 1, 2).astype(np.int32)
    part = np.where(u < 32, np.where(v < 16, 2, 1), 3).astype(np.int32)
    labels = Labels(
        obj,
        part,
        ("background", "mug", "pan"),
        ("background", "mug/body", "mug/handle", "pan/head"),
    )
    return Frame(
        rgb=np.zeros((h, w, 3), np.uint8),
        depth=np.full((h, w), height_m, np.float32),
        K=K,
        T_world_cam=T,
        camera="wrist",
        labels=labels,
    )


def test_bilinear_sample_at_cell_centres_is_the_cell_and_skips_invalid_cells() -> None:
    fmap = torch.arange(3 * 4 * 2, dtype=torch.float32).reshape(3, 4, 2)  # h=3, w=4, C=2
    valid = torch.ones(3, 4, dtype=torch.bool)
    # A 12x16 image: cell (r, c) covers pixels 4r..4r+3 x 4c..4c+3, its centre lies between
    # pixel centres; two pixels symmetric about cell (1, 1)'s centre average to its value
    # (bilinear is linear between the cell centres).
    uv = np.array([[5, 5], [6, 6]])
    f, wgt = sample_map_bilinear(fmap, valid, uv, (12, 16))
    assert torch.allclose(f.mean(0), fmap[1, 1], atol=1e-5)
    assert not torch.allclose(f[0], fmap[1, 1]) and torch.allclose(wgt, torch.ones(2))
    # With only that cell valid, a sample near it is its value, with a partial weight.
    only = torch.zeros(3, 4, dtype=torch.bool)
    only[1, 1] = True
    f2, w2 = sample_map_bilinear(fmap, only, uv[:1], (12, 16))
    assert torch.allclose(f2[0], fmap[1, 1], atol=1e-5) and 0.5 < float(w2[0]) < 1


def test_lifted_points_are_fused_and_labelled() -> None:
    src = SimLabelFeatures(SimLabelConfig(patch_px=8), encoder=OneHotEncoder())
    cfg = PointBaselineConfig(stride=2, voxel_m=0.01)
    one = lift_point_features([_frame()], src, cfg)
    two = lift_point_features([_frame(), _frame()], src, cfg)
    assert len(one) == len(two) == 24 * 32  # the same pixels fall into the same voxels
    assert np.allclose(one.points, two.points)
    assert np.allclose(one.points[:, 2], 0.0, atol=1e-9)
    assert torch.allclose(one.object_features, two.object_features, atol=1e-5)
    gt = one.truth
    mug = gt.object_mask("mug")
    assert np.array_equal(mug, one.points[:, 0] < 0)  # left half of the image: x < 0
    assert gt.part_mask("mug/handle").sum() == 8 * 16  # rows 0..15 of the left half, stride 2
    with pytest.raises(ValueError, match="no frames"):
        lift_point_features([], src, cfg)


def test_point_query_selects_the_object_and_part() -> None:
    enc = OneHotEncoder()
    src = SimLabelFeatures(SimLabelConfig(patch_px=8), encoder=enc)
    # 0.3 m away: 5 mm pixels, dense enough for the query's DBSCAN (10 neighbours).
    frames = [_frame(0.0, 0.3), _frame(0.004, 0.3)]
    cloud = lift_point_features(frames, src, PointBaselineConfig(stride=2))
    q = PointQuery(cloud, enc)
    gt = cloud.truth
    mug = q.object("mug")
    assert not mug.empty and selection_iou(mug, gt.object_mask("mug"), gt.known) > 0.8
    handle = q.part("handle", mug)
    assert set(handle.indices.tolist()) <= set(mug.indices.tolist())
    assert selection_iou(handle, gt.part_mask("mug/handle"), gt.known) > 0.6
    absent = q.object("giraffe")  # unknown word: below the similarity floor everywhere
    assert absent.empty and "giraffe" in absent.reason
    assert q.part("handle", absent).empty
