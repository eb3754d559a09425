"""``GaussianScene``: the mutable container of a 3-D feature Gaussian scene.

Parameterisation (what is stored, and so what is optimised and saved):

- ``means [N,3]`` world positions [m];
- ``quats [N,4]`` rotations, wxyz, not necessarily unit (normalised when rendered);
- ``log_scales [N,3]`` natural log of the per-axis standard deviations [m];
- ``opacity_logits [N]`` logit of opacity (``opacities`` applies the sigmoid);
- ``sh_dc [N,3]`` the colour as a 3DGS degree-0 spherical-harmonic coefficient:
  ``colors = clamp(0.5 + SH_C0 * sh_dc, 0, 1)``. Storing the 3DGS coefficient rather than
  the [0, 1] colour makes the ``.ply`` round trip bit-exact and keeps 3DGS's learning rate
  meaningful. ``colors`` reads and writes it as RGB in [0, 1];
- ``latents [N,D]`` low-dimensional features, decoded by ``decoder`` into CLIP space;
- ``decoder`` an ``nn.Module`` or None, with ``decoder_config`` = ``{"class": name,
  "kwargs": {...}}`` so that it can be rebuilt when loaded: a scene file may name only the
  decoders of ``splat.decoders.DECODERS`` (by short name, never a code path), so only those save;
- ``metadata`` a JSON-serialisable dict (provenance, build report, ...);
- ``objects`` the object list (:mod:`splat.scene_objects`), a tuple of frozen values
  whose indices point into this scene's Gaussians (a :meth:`GaussianScene.subset` has none).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch

from splat.scene_objects import SceneObject

SH_C0 = 0.28209479177387814  # Y_0^0 = 1 / (2 sqrt(pi)), as in 3DGS

PARAM_NAMES = ("means", "quats", "log_scales", "opacity_logits", "sh_dc", "latents")


def rgb_to_sh_dc(rgb: torch.Tensor) -> torch.Tensor:
    """3DGS colour coefficient [...,3] of an RGB colour [...,3] in [0, 1]."""
    return (rgb - 0.5) / SH_C0


def sh_dc_to_rgb(sh_dc: torch.Tensor) -> torch.Tensor:
    """RGB [...,3] in [0, 1] of a 3DGS colour coefficient [...,3]."""
    return (0.5 + SH_C0 * sh_dc).clamp(0.0, 1.0)


class GaussianScene:
    """N Gaussians with colour, latent features and an optional feature decoder.

    Missing parameters get defaults: identity rotations, 1 cm scales, opacity 0.1, grey
    colour, zero latents. ``colors`` (RGB in [0, 1]) and ``sh_dc`` are alternatives.
    """

    def __init__(
        self,
        means: torch.Tensor,  # [N,3]
        quats: torch.Tensor | None = None,  # [N,4] wxyz
        log_scales: torch.Tensor | None = None,  # [N,3]
        opacity_logits: torch.Tensor | None = None,  # [N]
        colors: torch.Tensor | None = None,  # [N,3] in [0,1]
        latents: torch.Tensor | None = None,  # [N,D]
        *,
        sh_dc: torch.Tensor | None = None,  # [N,3]
        latent_dim: int = 16,
        decoder: torch.nn.Module | None = None,
        decoder_config: dict[str, Any] | None = None,
        metadata: dict[str, Any] | None = None,
        objects: tuple[SceneObject, ...] = (),
    ) -> None:
        means = torch.as_tensor(means, dtype=torch.float32)
        if means.ndim != 2 or means.shape[1] != 3:
            raise ValueError(f"GaussianScene: means must be [N,3], got {tuple(means.shape)}")
        n, dev = means.shape[0], means.device

        def _or(t: torch.Tensor | None, default: torch.Tensor) -> torch.Tensor:
            return default if t is None else torch.as_tensor(t, dtype=torch.float32).to(dev)

        if colors is not None and sh_dc is not None:
            raise ValueError("GaussianScene: give colors or sh_dc, not both")
        if colors is not None:
            sh_dc = rgb_to_sh_dc(torch.as_tensor(colors, dtype=torch.float32))
        identity = torch.zeros(n, 4, device=dev)
        identity[:, 0] = 1.0
        logit_01 = math.log(0.1 / 0.9)
        self.means = means
        self.quats = _or(quats, identity)
        self.log_scales = _or(log_scales, torch.full((n, 3), math.log(0.01), device=dev))
        self.opacity_logits = _or(opacity_logits, torch.full((n,), logit_01, device=dev))
        self.sh_dc = _or(sh_dc, torch.zeros(n, 3, device=dev))
        self.latents = _or(latents, torch.zeros(n, latent_dim, device=dev))
        self.decoder = decoder
        self.decoder_config = decoder_config
        self.metadata: dict[str, Any] = dict(metadata or {})
        self.objects: tuple[SceneObject, ...] = tuple(objects)
        self.validate()

    # --- shape checks -------------------------------------------------------------------
    def validate(self) -> None:
        """Raise ValueError unless every parameter has N rows and the documented width."""
        n = self.means.shape[0]
        want = {"means": 3, "quats": 4, "log_scales": 3, "sh_dc": 3}
        for name, width in want.items():
            t = getattr(self, name)
            if tuple(t.shape) != (n, width):
                raise ValueError(
                    f"GaussianScene: {name} must be [{n},{width}], got {tuple(t.shape)}"
                )
        if tuple(self.opacity_logits.shape) != (n,):
            raise ValueError(
                f"GaussianScene: opacity_logits must be [{n}], "
                f"got {tuple(self.opacity_logits.shape)}"
            )
        if self.latents.ndim != 2 or self.latents.shape[0] != n:
            raise ValueError(
                f"GaussianScene: latents must be [{n},D], got {tuple(self.latents.shape)}"
            )

    # --- derived views ------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self.means.shape[0])

    def __repr__(self) -> str:
        dec = type(self.decoder).__name__ if self.decoder is not None else None
        return f"GaussianScene(n={len(self)}, latent_dim={self.latent_dim}, decoder={dec})"

    @property
    def latent_dim(self) -> int:
        return int(self.latents.shape[1])

    @property
    def device(self) -> torch.device:
        return self.means.device

    @property
    def colors(self) -> torch.Tensor:  # [N,3] in [0,1]
        return sh_dc_to_rgb(self.sh_dc)

    @colors.setter
    def colors(self, rgb: torch.Tensor) -> None:
        self.sh_dc = rgb_to_sh_dc(torch.as_tensor(rgb, dtype=torch.float32).to(self.device))

    @property
    def opacities(self) -> torch.Tensor:  # [N] in (0,1)
        return torch.sigmoid(self.opacity_logits)

    @property
    def scales(self) -> torch.Tensor:  # [N,3] [m]
        return torch.exp(self.log_scales)

    def params(self) -> dict[str, torch.Tensor]:
        """The per-Gaussian tensors by name (the same objects, not copies)."""
        return {name: getattr(self, name) for name in PARAM_NAMES}

    def set_params(self, params: dict[str, torch.Tensor]) -> None:
        """Replace per-Gaussian tensors (all with the same N)."""
        for name, t in params.items():
            if name not in PARAM_NAMES:
                raise ValueError(f"GaussianScene: unknown parameter {name!r}")
            setattr(self, name, t)
        self.validate()

    # --- copies -------------------------------------------------------------------------
    def _with_params(
        self,
        params: dict[str, torch.Tensor],
        decoder: torch.nn.Module | None,
        objects: tuple[SceneObject, ...],
    ):
        out = GaussianScene.__new__(GaussianScene)
        for name, t in params.items():
            setattr(out, name, t)
        out.decoder = decoder
        out.decoder_config = copy.deepcopy(self.decoder_config)
        out.metadata = copy.deepcopy(self.metadata)
        out.objects = objects  # frozen values: shared, not copied
        out.validate()
        return out

    def clone(self) -> GaussianScene:
        """A deep copy (tensors detached and cloned, decoder deep-copied)."""
        params = {k: v.detach().clone() for k, v in self.params().items()}
        return self._with_params(params, copy.deepcopy(self.decoder), self.objects)

    def subset(self, mask: torch.Tensor) -> GaussianScene:
        """The Gaussians selected by a bool mask [N] or an index tensor [M] (copies; the
        decoder is shared, since it is not per-Gaussian)."""
        mask = torch.as_tensor(mask, device=self.device)
        if mask.dtype == torch.bool and mask.shape != (len(self),):
            raise ValueError(f"subset: bool mask must be [{len(self)}], got {tuple(mask.shape)}")
        params = {k: v.detach()[mask].clone() for k, v in self.params().items()}
        return self._with_params(params, self.decoder, ())  # its indices name other Gaussians

    def to(self, device: str | torch.device) -> GaussianScene:
        """A copy on ``device`` (the decoder is moved, not copied)."""
        params = {k: v.detach().to(device) for k, v in self.params().items()}
        decoder = self.decoder.to(device) if self.decoder is not None else None
        return self._with_params(params, decoder, self.objects)

    # --- decoder ------------------------------------------------------------------------
    def set_decoder(self, decoder: torch.nn.Module | None, **kwargs: Any) -> None:
        """Attach ``decoder`` and remember how to rebuild it: ``type(decoder)(**kwargs)``
        must construct an equivalent module (kwargs must be JSON-serialisable)."""
        self.decoder = decoder
        if decoder is None:
            self.decoder_config = None
            return
        from splat.decoders import decoder_name

        self.decoder_config = {"class": decoder_name(type(decoder)), "kwargs": kwargs}

    # --- geometry edits -----------------------------------------------------------------
    def apply_rigid(self, T: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Move the selected Gaussians (bool [N] or indices; all when None) by the rigid
        transform ``T [4,4]`` (world -> world), rotating their orientations too."""
        T = torch.as_tensor(T, dtype=torch.float32, device=self.device)
        sel = slice(None) if mask is None else torch.as_tensor(mask, device=self.device)
        R, t = T[:3, :3], T[:3, 3]
        with torch.no_grad():
            means = self.means.detach().clone()
            means[sel] = means[sel] @ R.T + t
            quats = self.quats.detach().clone()
            quats[sel] = quat_multiply(matrix_to_quat(R)[None], quats[sel])
        self.means, self.quats = means, quats


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product [...,4] of wxyz quaternions a [...,4] and b [...,4]."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Unit wxyz quaternion [4] of a rotation matrix [3,3] (Shepperd's method)."""
    R = R.double()
    tr = R.trace()
    if tr > 0:
        s = torch.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = torch.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = torch.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = torch.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = torch.stack(q)
    return (q / q.norm()).float()
