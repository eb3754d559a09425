"""GaussianScene: defaults, views, copies, rigid edits."""

from __future__ import annotations

import math

import pytest
import torch

from splat.scene import GaussianScene, matrix_to_quat, quat_multiply, rgb_to_sh_dc


def _scene(n: int = 5, d: int = 4) -> GaussianScene:
    g = torch.Generator().manual_seed(0)
    return GaussianScene(
        means=torch.randn(n, 3, generator=g),
        colors=torch.rand(n, 3, generator=g),
        latents=torch.randn(n, d, generator=g),
        metadata={"a": 1},
    )


def test_defaults_and_views() -> None:
    s = GaussianScene(torch.zeros(3, 3), latent_dim=7)
    assert len(s) == 3 and s.latent_dim == 7
    assert torch.allclose(s.opacities, torch.full((3,), 0.1))
    assert torch.equal(s.quats[:, 0], torch.ones(3))
    assert torch.allclose(s.scales, torch.full((3, 3), 0.01))
    assert torch.allclose(s.colors, torch.full((3, 3), 0.5))


def test_colors_setter_roundtrip_and_clamp() -> None:
    s = _scene()
    rgb = torch.tensor([[0.0, 0.25, 1.0]]).repeat(5, 1)
    s.colors = rgb
    assert torch.allclose(s.colors, rgb, atol=1e-6)
    s.sh_dc = rgb_to_sh_dc(torch.full((5, 3), 2.0))
    assert s.colors.max() == 1.0


def test_shape_errors() -> None:
    with pytest.raises(ValueError, match="means"):
        GaussianScene(torch.zeros(3, 2))
    with pytest.raises(ValueError, match="quats"):
        GaussianScene(torch.zeros(3, 3), quats=torch.zeros(2, 4))
    with pytest.raises(ValueError, match="colors or sh_dc"):
        GaussianScene(torch.zeros(1, 3), colors=torch.zeros(1, 3), sh_dc=torch.zeros(1, 3))


def test_subset_clone_to() -> None:
    s = _scene()
    mask = torch.tensor([True, False, True, False, False])
    sub = s.subset(mask)
    assert len(sub) == 2 and torch.equal(sub.means, s.means[mask])
    sub.means += 1  # a copy
    assert not torch.equal(sub.means, s.means[mask])
    assert len(s.subset(torch.tensor([4, 0]))) == 2
    c = s.clone()
    c.latents.zero_()
    assert s.latents.abs().sum() > 0
    assert c.metadata == {"a": 1} and c.metadata is not s.metadata
    assert s.to("cpu").device.type == "cpu"
    with pytest.raises(ValueError, match="mask"):
        s.subset(torch.tensor([True]))


def test_apply_rigid_moves_only_mask() -> None:
    s = _scene()
    a = math.pi / 2
    T = torch.eye(4)
    T[:3, :3] = torch.tensor(
        [[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]]
    )
    T[:3, 3] = torch.tensor([1.0, 2.0, 3.0])
    before = s.clone()
    mask = torch.tensor([True, True, False, False, False])
    s.apply_rigid(T, mask)
    assert torch.allclose(s.means[:2], before.means[:2] @ T[:3, :3].T + T[:3, 3], atol=1e-6)
    assert torch.equal(s.means[2:], before.means[2:])
    q = matrix_to_quat(T[:3, :3])
    assert torch.allclose(s.quats[:2], quat_multiply(q[None], before.quats[:2]), atol=1e-6)


def test_matrix_to_quat_roundtrip() -> None:
    from robot_io.geometry import quat_wxyz_to_matrix

    g = torch.Generator().manual_seed(1)
    for _ in range(20):
        q = torch.randn(4, generator=g)
        q = q / q.norm()
        R = torch.from_numpy(quat_wxyz_to_matrix(q.double().numpy())).float()
        q2 = matrix_to_quat(R)
        assert torch.allclose(q2 * torch.sign(q2[0]), q * torch.sign(q[0]), atol=1e-5)


def test_import_splat_is_light() -> None:
    import subprocess
    import sys

    code = (
        "import sys, splat; splat.GaussianScene; splat.SplatConfig; "
        "assert 'open3d' not in sys.modules and 'gsplat' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
