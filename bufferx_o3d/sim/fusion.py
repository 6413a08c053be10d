"""Fragments: many depth frames along a path fused into one cloud, as 3DMatch builds its fragments."""

from __future__ import annotations

import numpy as np

from .raycast import RayCaster
from .sensors.base import RangeSensor
from .voxel import voxel_downsample


def fuse_fragment(caster: RayCaster, sensor: RangeSensor, poses: list[np.ndarray], rng: np.random.Generator,
                  voxel_size: float = 0.01) -> np.ndarray:
    """Scan from every pose, average the returns per voxel (as TSDF fusion averages noise), and express
    the fragment in the frame of the first pose. Returns an ``(N, 3)`` float64 array."""
    if not poses:
        raise ValueError("a fragment needs at least one pose")
    world = []
    for T in poses:
        p = sensor.scan(caster, T, rng)
        world.append(p @ T[:3, :3].T + T[:3, 3])
    fused = voxel_downsample(np.concatenate(world), voxel_size)
    T0 = poses[0]
    return (fused - T0[:3, 3]) @ T0[:3, :3]
