"""The synthetic mug as a Gaussian scene, shared by the grasp tests and the grasp checks'."""

from __future__ import annotations

import numpy as np

from grasp.synthetic import synthetic_mug

# Cameras around the mug (the build's camera positions that propose_on_scene is given).
CAMS = np.array(
    [[0.35, 0.0, 0.35], [0.0, 0.35, 0.35], [0.0, -0.35, 0.35], [0.05, 0.0, 0.5], [-0.3, 0, 0.3]]
)


def flat_mug_scene():
    """(scene, its synthetic mug, the dense truth): the mug as flat, opaque Gaussians."""
    import torch

    from splat.scene import GaussianScene

    truth = synthetic_mug(20000, seed=1)
    g = synthetic_mug(4000, seed=2)
    # Splats (σ 2.5 mm across, 0.8 mm thick) lying on the surface.
    scene = GaussianScene(
        torch.as_tensor(g.points, dtype=torch.float32),
        quats=torch.as_tensor(g.quats, dtype=torch.float32),
        log_scales=torch.as_tensor(np.tile(np.log([0.0025, 0.0025, 0.0008]), (len(g.points), 1))),
        opacity_logits=torch.full((len(g.points),), 3.0),
    )
    return scene, g, truth
