"""False colours of the scene's language features, for the operator's "PCA view".

Each Gaussian's decoded object feature is projected on the features' top three principal
components, which become red, green and blue: Gaussians with similar features (one object,
one part) share a colour, so what was distilled can be checked by eye.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812

from splat.query import check_decoder
from splat.scene import GaussianScene


@torch.no_grad()
def decode_features(
    scene: GaussianScene, head: str = "object", chunk: int = 65_536
) -> torch.Tensor:  # -> [N,C] unit rows
    """Every Gaussian's decoded feature (normalised), chunked."""
    dec = check_decoder(scene)
    lin = dec.head(head)
    out = [
        F.normalize(lin(dec.hidden(scene.latents.detach()[s : s + chunk])), dim=-1)
        for s in range(0, len(scene), chunk)
    ]
    return torch.cat(out) if out else torch.zeros(0, dec.out_dim)


def pca_colors(features: torch.Tensor, max_fit: int = 20_000, seed: int = 0) -> torch.Tensor:
    """3-channel PCA colouring [N,3] in [0,1] of features [N,C]: the top three principal
    components (fitted on at most ``max_fit`` rows), each mapped from its 1st-99th
    percentile range to [0, 1] so a few outliers do not wash the colours out."""
    x = features.detach().float()
    n = x.shape[0]
    if n == 0:
        return torch.zeros(0, 3)
    gen = torch.Generator().manual_seed(seed)
    fit = x[torch.randperm(n, generator=gen)[:max_fit]] if n > max_fit else x
    mu = fit.mean(0)
    _, _, V = torch.linalg.svd(fit - mu, full_matrices=False)  # V [k,C]
    comps = V[:3]
    if comps.shape[0] < 3:
        comps = torch.cat([comps, torch.zeros(3 - comps.shape[0], x.shape[1])])
    y = (x - mu) @ comps.T  # [N,3]
    lo = torch.quantile(y[:max_fit], 0.01, dim=0)
    hi = torch.quantile(y[:max_fit], 0.99, dim=0)
    return ((y - lo) / (hi - lo).clamp(min=1e-8)).clamp(0.0, 1.0)
