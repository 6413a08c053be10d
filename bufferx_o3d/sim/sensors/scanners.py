"""Scanners swept by a mount: a terrestrial laser scanner (FARO Focus) and a rotating 2-D Hokuyo.

Sensor frame: x forward, y left, z up (the mount's axis of rotation is z).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .base import RangeSensor


@dataclass(frozen=True)
class TerrestrialScanner(RangeSensor):
    """A tripod TLS: 360 deg azimuth x elevations ``elevation_deg`` at ``step_deg`` both ways."""

    step_deg: float = 0.2
    elevation_deg: tuple[float, float] = (-60.0, 90.0)

    def ray_directions(self, rng: np.random.Generator) -> np.ndarray:
        return _tls_rays(self.step_deg, self.elevation_deg)

    def describe(self) -> dict:
        out = super().describe()
        out.update(step_deg=self.step_deg, elevation_deg=list(self.elevation_deg), range_sigma_m=self.sigma)
        return out


@lru_cache(maxsize=4)
def _tls_rays(step_deg: float, elevation_deg: tuple[float, float]) -> np.ndarray:
    az = np.radians(np.arange(0.0, 360.0, step_deg))
    el = np.radians(np.arange(elevation_deg[0], elevation_deg[1] + 1e-9, step_deg))
    A, E = np.meshgrid(az, el, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    d.setflags(write=False)
    return d


@dataclass(frozen=True)
class RotatingScanner2D(RangeSensor):
    """A 2-D line scanner (``fov_deg`` in its plane at ``resolution_deg``) whose vertical scan plane turns
    about z through 180 degrees in ``lines`` steps; the plane's blind wedge points down at the mount."""

    fov_deg: float = 270.0
    resolution_deg: float = 0.25
    lines: int = 100

    def ray_directions(self, rng: np.random.Generator) -> np.ndarray:
        return _rotating_rays(self.fov_deg, self.resolution_deg, self.lines)

    def describe(self) -> dict:
        out = super().describe()
        out.update(fov_deg=self.fov_deg, resolution_deg=self.resolution_deg, lines=self.lines, range_sigma_m=self.sigma)
        return out


@lru_cache(maxsize=4)
def _rotating_rays(fov_deg: float, resolution_deg: float, lines: int) -> np.ndarray:
    half = fov_deg / 2
    alpha = np.radians(np.arange(-half, half + 1e-9, resolution_deg))  # from +z (up) within the plane
    beta = np.pi * np.arange(lines) / lines  # the plane's heading
    A, B = np.meshgrid(alpha, beta, indexing="ij")
    d = np.stack([np.sin(A) * np.cos(B), np.sin(A) * np.sin(B), np.cos(A)], axis=-1).reshape(-1, 3)
    d.setflags(write=False)
    return d


def faro_focus() -> TerrestrialScanner:
    """FARO Focus Premium-like TLS: 360 x 150 deg (-60..+90 elevation) at 0.2 deg, 0.6-70 m, 1 mm noise."""
    return TerrestrialScanner(
        name="faro_focus", min_range=0.6, max_range=70.0, sigma=0.001, grazing_cos=0.05, dropout=0.005
    )


def hokuyo_rotating() -> RotatingScanner2D:
    """Hokuyo UTM-30LX on a turning mount (ETH): 270 deg at 0.25 deg per line, 100 lines over a half
    turn (1.8 deg apart), 0.1-30 m, +-3 cm (1 cm sigma)."""
    return RotatingScanner2D(
        name="hokuyo_utm30lx_rotating", min_range=0.1, max_range=30.0, sigma=0.01, dropout=0.01, incidence_gain=0.2
    )
