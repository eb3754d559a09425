"""The reference-grid feature loss: area pooling and its forward model."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from splat.features.distill import (
    FeatureConfig,
    FeatureDecoder,
    make_feature_loss,
    pool_to_grid,
)
from splat.features.protocols import ReferenceFeatures


def test_pool_to_grid_matches_a_plain_cell_average() -> None:
    x = torch.randn(12, 18, 5)
    got = pool_to_grid(x, (4, 6))
    want = torch.stack(
        [
            torch.stack([x[3 * r : 3 * r + 3, 3 * c : 3 * c + 3].mean((0, 1)) for c in range(6)])
            for r in range(4)
        ]
    )
    assert torch.allclose(got, want, atol=1e-6)
    assert pool_to_grid(torch.randn(7, 10, 3), (3, 4)).shape == (3, 4, 3)  # fractional cells


def identity_decoder(dim: int) -> FeatureDecoder:
    """Object and part heads that return the (non-negative) latent itself."""
    dec = FeatureDecoder(dim, dim, hidden=dim)
    with torch.no_grad():
        for lin in (dec.trunk, dec.object_head, dec.part_head):
            lin.weight.copy_(torch.eye(dim))
            lin.bias.zero_()
    return dec


@torch.no_grad()
def test_reference_grid_loss_is_zero_for_the_sharp_field_that_made_the_cells() -> None:
    # Two unit "words"; the sharp per-pixel labels split each 4x4 cell in the middle, so
    # every reference cell is the half-half blend, as a patch feature at a boundary is.
    a, b = torch.eye(2)
    sharp = torch.zeros(8, 8, 2)
    sharp[:, 0::4], sharp[:, 1::4] = a, a
    sharp[:, 2::4], sharp[:, 3::4] = b, b
    cells = pool_to_grid(sharp, (2, 2))
    valid = torch.ones(2, 2, dtype=torch.bool)
    refs = {0: ReferenceFeatures(cells, valid, cells.clone(), valid.clone())}
    render = SimpleNamespace(features=sharp)
    dec = identity_decoder(2)
    on_grid = make_feature_loss(dec, refs, FeatureConfig(lambda_feature=1.0))
    on_render = make_feature_loss(dec, refs, FeatureConfig(lambda_feature=1.0, loss_grid="render"))
    assert float(on_grid(render, 0)) == pytest.approx(0.0, abs=1e-5)
    # Upsampling the blended cells instead penalises the sharp field (its target is the blur).
    assert float(on_render(render, 0)) > 0.1
    blur = SimpleNamespace(features=F.normalize(torch.ones(8, 8, 2), dim=-1))
    assert float(on_render(blur, 0)) < float(on_render(render, 0))


@torch.no_grad()
def test_reference_grid_falls_back_when_the_render_is_smaller() -> None:
    cells = F.normalize(torch.rand(6, 6, 3) + 0.1, dim=-1)
    valid = torch.ones(6, 6, dtype=torch.bool)
    refs = {0: ReferenceFeatures(cells, valid, cells, valid)}
    z = torch.rand(4, 4, 3)
    dec = identity_decoder(3)
    a = make_feature_loss(dec, refs, FeatureConfig())(SimpleNamespace(features=z), 0)
    b = make_feature_loss(dec, refs, FeatureConfig(loss_grid="render"))(
        SimpleNamespace(features=z), 0
    )
    assert float(a) == pytest.approx(float(b))
    with pytest.raises(ValueError, match="loss_grid"):
        FeatureConfig(loss_grid="pixels")
