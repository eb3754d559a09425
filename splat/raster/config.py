"""Rasteriser settings shared by every backend."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RasterConfig:
    """How Gaussians become pixels. Defaults are gsplat 1.5's, so both backends agree.

    ``alpha_threshold``, ``max_alpha`` and ``transmittance_cutoff`` are compile-time
    constants in gsplat's CUDA kernels: the gsplat backend refuses other values.
    """

    tile_size: int = 16
    """Tile edge in pixels for gsplat's binning (the torch backend bins per pixel)."""
    eps2d: float = 0.3
    """Added to the 2-D covariance diagonal (pixels²): the 3DGS low-pass filter, so a
    Gaussian never shrinks below about a pixel and aliases."""
    alpha_threshold: float = 1.0 / 255.0
    """A Gaussian whose alpha at a pixel is below this is skipped there (3DGS, gsplat)."""
    max_alpha: float = 0.999
    """Per-Gaussian alpha is clamped to this so transmittance never hits exactly zero
    (gsplat's value; the original 3DGS code uses 0.99)."""
    transmittance_cutoff: float = 1e-4
    """A pixel stops compositing before the Gaussian that would take its transmittance to
    this or below (exclusive, as in gsplat)."""
    extent_sigmas: float = 3.33
    """Screen-space radius in standard deviations, further tightened by opacity (a faint
    Gaussian drops below ``alpha_threshold`` sooner), as gsplat does."""
    max_radius_px: float | None = None
    """Clamp on the screen-space radius (pixels) when choosing which pixels a Gaussian
    touches; ``None`` = no clamp (exact, matches gsplat). Set it to bound time and memory
    when Gaussians come very close to the camera; it crops their footprint."""
    near: float = 0.01
    """Gaussians whose camera-space z is below this (metres) are culled."""
    far: float = 100.0
    """Gaussians whose camera-space z is above this (metres) are culled."""

    def __post_init__(self) -> None:
        if self.tile_size <= 0:
            raise ValueError(f"RasterConfig.tile_size must be positive, got {self.tile_size}")
        if self.eps2d < 0:
            raise ValueError(f"RasterConfig.eps2d must be >= 0, got {self.eps2d}")
        if not 0.0 < self.alpha_threshold < self.max_alpha < 1.0:
            raise ValueError(
                "RasterConfig needs 0 < alpha_threshold < max_alpha < 1, got "
                f"alpha_threshold={self.alpha_threshold}, max_alpha={self.max_alpha}"
            )
        if not 0.0 <= self.transmittance_cutoff < 1.0:
            raise ValueError(
                f"RasterConfig.transmittance_cutoff must be in [0, 1), got "
                f"{self.transmittance_cutoff}"
            )
        if self.extent_sigmas <= 0:
            raise ValueError(
                f"RasterConfig.extent_sigmas must be positive, got {self.extent_sigmas}"
            )
        if self.max_radius_px is not None and self.max_radius_px <= 0:
            raise ValueError(
                f"RasterConfig.max_radius_px must be positive or None, got {self.max_radius_px}"
            )
        if not 0.0 < self.near < self.far:
            raise ValueError(
                f"RasterConfig needs 0 < near < far, got near={self.near}, far={self.far}"
            )
