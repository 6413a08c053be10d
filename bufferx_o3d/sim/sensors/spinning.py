"""Spinning multi-beam LiDARs: a fixed table of beam elevations swept through 360 degrees.

Sensor frame: x forward, y left, z up. Beam tables are the published ones (uniform where the maker
specifies a uniform spread; HDL-64E as its two laser blocks).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .base import RangeSensor


@dataclass(frozen=True)
class SpinningLidar(RangeSensor):
    """``len(elevations_deg)`` beams, ``columns`` firings per revolution; every other row can be shifted
    by half a column (``stagger``), which turns the grid into a honeycomb lattice."""

    elevations_deg: tuple[float, ...] = ()
    columns: int = 1024
    stagger: bool = False

    def ray_directions(self, rng: np.random.Generator) -> np.ndarray:
        if not self.elevations_deg:
            raise ValueError(f"{self.name}: no beam elevations")
        return _spin_rays(self.elevations_deg, self.columns, self.stagger)

    @property
    def rings(self) -> int:
        return len(self.elevations_deg)

    def describe(self) -> dict:
        out = super().describe()
        el = np.asarray(self.elevations_deg)
        out.update(
            beams=self.rings,
            columns=self.columns,
            elevation_deg=[float(el.min()), float(el.max())],
            range_sigma_m=self.sigma,
            pattern="honeycomb" if self.stagger else "grid",
        )
        return out


@lru_cache(maxsize=16)
def _spin_rays(elevations_deg: tuple[float, ...], columns: int, stagger: bool) -> np.ndarray:
    el = np.radians(np.asarray(elevations_deg, dtype=np.float64))[:, None]
    az = 2 * np.pi * np.arange(columns)[None, :] / columns
    if stagger:
        az = az + (np.arange(len(elevations_deg))[:, None] % 2) * np.pi / columns
    el, az = np.broadcast_arrays(el, az)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    d.setflags(write=False)
    return d


def _uniform(top: float, bottom: float, n: int) -> tuple[float, ...]:
    return tuple(float(x) for x in np.round(np.linspace(top, bottom, n), 4))


def vlp16() -> SpinningLidar:
    """Velodyne VLP-16: 16 beams at -15..+15 deg every 2 deg, 0.2 deg azimuth (10 Hz), 100 m, +-3 cm."""
    return SpinningLidar(
        name="vlp16",
        min_range=0.5,
        max_range=100.0,
        sigma=0.015,
        dropout=0.03,
        elevations_deg=_uniform(15.0, -15.0, 16),
        columns=1800,
    )


def hdl64e() -> SpinningLidar:
    """Velodyne HDL-64E (KITTI): upper block 32 lasers +2.0..-8.33 deg, lower block 32 lasers
    -8.83..-24.33 deg, ~0.18 deg azimuth at 10 Hz, 120 m, ~2 cm."""
    return SpinningLidar(
        name="hdl64e",
        min_range=0.9,
        max_range=120.0,
        sigma=0.012,
        dropout=0.03,
        elevations_deg=_uniform(2.0, -8.33, 32) + _uniform(-8.83, -24.33, 32),
        columns=2000,
    )


def os1_64() -> SpinningLidar:
    """Ouster OS1-64 (Gen1, Newer College): 64 beams over 33.2 deg (+-16.6), 1024 columns, 120 m."""
    return SpinningLidar(
        name="os1_64",
        min_range=0.8,
        max_range=120.0,
        sigma=0.015,
        dropout=0.03,
        elevations_deg=_uniform(16.6, -16.6, 64),
        columns=1024,
    )


def os0_128() -> SpinningLidar:
    """Ouster OS0-128: 128 beams over 90 deg (+-45), 1024 columns, 50 m."""
    return SpinningLidar(
        name="os0_128",
        min_range=0.3,
        max_range=50.0,
        sigma=0.015,
        dropout=0.03,
        elevations_deg=_uniform(45.0, -45.0, 128),
        columns=1024,
    )


def os2_128() -> SpinningLidar:
    """Ouster OS2-128 (HeLiPR 'Ouster2-128'): 128 beams over 22.5 deg (+-11.25), 1024 columns, 240 m."""
    return SpinningLidar(
        name="os2_128",
        min_range=1.0,
        max_range=240.0,
        sigma=0.02,
        dropout=0.03,
        elevations_deg=_uniform(11.25, -11.25, 128),
        columns=1024,
    )


def laser_bear_honeycomb() -> SpinningLidar:
    """Waymo's LiDAR as the paper names it (Laser Bear Honeycomb): 64 rows over -17.6..+2.4 deg (the
    WOD top LiDAR's field of view), 2650 columns, rows staggered into a honeycomb lattice, 75 m."""
    return SpinningLidar(
        name="laser_bear_honeycomb",
        min_range=0.5,
        max_range=75.0,
        sigma=0.02,
        dropout=0.03,
        elevations_deg=_uniform(2.4, -17.6, 64),
        columns=2650,
        stagger=True,
    )
