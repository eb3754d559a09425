"""The operator's PCA view colours (app.feature_colors)."""

from __future__ import annotations

import torch

from app.feature_colors import pca_colors


def test_pca_colors_shape_and_range() -> None:
    f = torch.randn(500, 32)
    c = pca_colors(f)
    assert c.shape == (500, 3) and float(c.min()) >= 0 and float(c.max()) <= 1
    assert float(c.std(0).min()) > 0.05
    assert pca_colors(torch.zeros(0, 8)).shape == (0, 3)
