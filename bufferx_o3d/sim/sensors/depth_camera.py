"""Pinhole depth cameras: Kinect-like structured light, the iPhone LiDAR depth stream, an object scanner.

Camera frame as in 3DMatch / OpenCV: x right, y down, z forward (the optical axis).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..raycast import RayCaster
from .base import RangeSensor


@dataclass(frozen=True)
class DepthCamera(RangeSensor):
    """A pinhole depth camera; noise std on depth z is ``sigma + quad * (z - z0)^2 + lin * z``.

    A structured-light camera (``baseline`` > 0) also loses pixels the projector, ``baseline`` metres
    along +x, cannot see (the shadows next to depth edges that real Kinect frames show).
    """

    width: int = 320
    height: int = 240
    hfov_deg: float = 57.0
    vfov_deg: float = 43.0
    quad: float = 0.0019
    lin: float = 0.0
    z0: float = 0.4
    baseline: float = 0.0

    def intrinsics(self) -> np.ndarray:
        fx = self.width / 2 / np.tan(np.radians(self.hfov_deg) / 2)
        fy = self.height / 2 / np.tan(np.radians(self.vfov_deg) / 2)
        return np.array([[fx, 0, (self.width - 1) / 2], [0, fy, (self.height - 1) / 2], [0, 0, 1.0]])

    def ray_directions(self, rng: np.random.Generator) -> np.ndarray:
        return _pixel_rays(self.width, self.height, self.hfov_deg, self.vfov_deg)

    def measured_range(self, directions: np.ndarray, t: np.ndarray) -> np.ndarray:
        return t * directions[:, 2]

    def range_sigma(self, z: np.ndarray) -> np.ndarray:
        return self.sigma + self.quad * (z - self.z0) ** 2 + self.lin * z

    def extra_valid(self, caster: RayCaster, T: np.ndarray, hits_world: np.ndarray) -> np.ndarray:
        if self.baseline <= 0:
            return np.ones(len(hits_world), dtype=bool)
        projector = T[:3, 3] + T[:3, 0] * self.baseline
        return caster.unoccluded(projector, hits_world, eps=5e-3)

    def depth_image(self, caster: RayCaster, T_world_sensor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One noisy depth frame, ``(height, width)`` float32 metres, 0 where there is no return."""
        idx, pts = self.measure(caster, T_world_sensor, rng)
        depth = np.zeros(self.width * self.height, dtype=np.float32)
        depth[idx] = pts[:, 2]
        return depth.reshape(self.height, self.width)

    def describe(self) -> dict:
        out = super().describe()
        out.update(
            resolution=[self.width, self.height],
            fov_deg=[self.hfov_deg, self.vfov_deg],
            noise=f"{self.sigma} + {self.quad} (z - {self.z0})^2 + {self.lin} z m",
        )
        return out


@lru_cache(maxsize=8)
def _pixel_rays(width: int, height: int, hfov_deg: float, vfov_deg: float) -> np.ndarray:
    fx = width / 2 / np.tan(np.radians(hfov_deg) / 2)
    fy = height / 2 / np.tan(np.radians(vfov_deg) / 2)
    u, v = np.meshgrid(np.arange(width), np.arange(height))
    d = np.stack([(u.ravel() - (width - 1) / 2) / fx, (v.ravel() - (height - 1) / 2) / fy, np.ones(u.size)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.setflags(write=False)
    return d


def kinect(width: int = 320, height: int = 240) -> DepthCamera:
    """Kinect v1-like structured light: 57 x 43 deg, 0.4-3.5 m, noise 0.0012 + 0.0019 (z - 0.4)^2."""
    return DepthCamera(
        name="kinect",
        min_range=0.4,
        max_range=3.5,
        sigma=0.0012,
        grazing_cos=0.2,
        dropout=0.02,
        width=width,
        height=height,
        hfov_deg=57.0,
        vfov_deg=43.0,
        quad=0.0019,
        z0=0.4,
        baseline=0.075,
    )


def iphone_lidar() -> DepthCamera:
    """iPhone 13 Pro LiDAR depth (ScanNet++ iPhone): 256 x 192, ~ 65 x 50 deg, 0.2-5 m, ~1 cm + 1% noise."""
    return DepthCamera(
        name="iphone_lidar",
        min_range=0.2,
        max_range=5.0,
        sigma=0.008,
        grazing_cos=0.1,
        dropout=0.01,
        width=256,
        height=192,
        hfov_deg=65.0,
        vfov_deg=50.0,
        quad=0.0,
        lin=0.01,
        z0=0.0,
        baseline=0.0,
    )


def structured_light_scanner() -> DepthCamera:
    """A desktop structured-light scanner for objects: 640 x 480, 40 x 30 deg, 0.15-1.0 m, ~0.1-0.3 mm noise."""
    return DepthCamera(
        name="structured_light_scanner",
        min_range=0.15,
        max_range=1.0,
        sigma=0.0001,
        grazing_cos=0.15,
        dropout=0.005,
        width=640,
        height=480,
        hfov_deg=40.0,
        vfov_deg=30.0,
        quad=0.0008,
        z0=0.15,
        baseline=0.1,
    )
