"""Non-repetitive and raster solid-state LiDARs: Livox Avia (rosette) and Aeva Aeries II (zig-zag raster).

Sensor frame: x forward, y left, z up. The pattern of each frame depends on the frame's start time,
drawn from the generator, so successive frames cover different parts of the field of view as real
non-repetitive scanners do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import RangeSensor


def _angles_to_dirs(az: np.ndarray, el: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)


@dataclass(frozen=True)
class RisleyLidar(RangeSensor):
    """A Risley-prism (rosette) scanner: each laser traces a1 e^{i w1 t} + a2 e^{-i w2 t}; ``lasers``
    channels sit ``laser_spacing_deg`` apart vertically; ``rate`` points per second, one frame ``period`` s."""

    hfov_deg: float = 70.4
    vfov_deg: float = 77.2
    rate: float = 240_000.0
    period: float = 0.1
    lasers: int = 6
    laser_spacing_deg: float = 1.2
    w1_hz: float = 173.3
    w2_hz: float = 103.7

    def ray_directions(self, rng: np.random.Generator) -> np.ndarray:
        per_laser = int(self.rate * self.period / self.lasers)
        t = rng.uniform(0.0, 1000.0) + np.arange(per_laser) / (self.rate / self.lasers)
        z = 0.5 * (np.exp(2j * np.pi * self.w1_hz * t) + np.exp(-2j * np.pi * self.w2_hz * t))
        az = np.radians(self.hfov_deg / 2) * z.real
        el = np.radians(self.vfov_deg / 2) * z.imag
        offs = np.radians(self.laser_spacing_deg) * (np.arange(self.lasers) - (self.lasers - 1) / 2)
        az = np.broadcast_to(az[None], (self.lasers, per_laser))
        el = np.clip(el[None] + offs[:, None], -np.radians(self.vfov_deg / 2), np.radians(self.vfov_deg / 2))
        return _angles_to_dirs(az, el)

    def describe(self) -> dict:
        out = super().describe()
        out.update(
            fov_deg=[self.hfov_deg, self.vfov_deg],
            points_per_frame=int(self.rate * self.period),
            pattern="rosette (non-repetitive)",
            range_sigma_m=self.sigma,
        )
        return out


@dataclass(frozen=True)
class RasterLidar(RangeSensor):
    """A raster scanner: ``lines`` zig-zag scan lines across ``hfov_deg`` x ``vfov_deg``, ``samples`` per
    line; each line is slanted by ``slant_deg`` (alternating sign) and the raster starts at a random phase."""

    hfov_deg: float = 120.0
    vfov_deg: float = 30.0
    lines: int = 96
    samples: int = 800
    slant_deg: float = 0.3

    def ray_directions(self, rng: np.random.Generator) -> np.ndarray:
        u = np.linspace(-0.5, 0.5, self.samples)[None, :]
        line = np.arange(self.lines)[:, None]
        sign = np.where(line % 2 == 0, 1.0, -1.0)
        phase = rng.uniform(0.0, 1.0)
        v = (line + phase) / self.lines - 0.5
        az = np.radians(self.hfov_deg) * u * sign
        el = np.radians(self.vfov_deg) * v + np.radians(self.slant_deg) * u * sign
        return _angles_to_dirs(np.broadcast_to(az, el.shape), el)

    def describe(self) -> dict:
        out = super().describe()
        out.update(
            fov_deg=[self.hfov_deg, self.vfov_deg],
            lines=self.lines,
            samples_per_line=self.samples,
            pattern="zig-zag raster",
            range_sigma_m=self.sigma,
        )
        return out


def livox_avia() -> RisleyLidar:
    """Livox Avia: non-repetitive rosette, 70.4 x 77.2 deg, 240k points/s (24k per 0.1 s frame), 6 lasers,
    190 m at 10 % reflectivity, 2 cm."""
    return RisleyLidar(name="livox_avia", min_range=1.0, max_range=190.0, sigma=0.02, dropout=0.02)


def aeva_aeries2() -> RasterLidar:
    """Aeva Aeries II (FMCW): 120 x 30 deg raster, 96 lines x 800 samples per 0.1 s frame, 300 m, 2 cm."""
    return RasterLidar(name="aeva_aeries2", min_range=1.0, max_range=300.0, sigma=0.02, dropout=0.02)
