"""Merge registered scans into one voxel-downsampled map, all at once or one scan at a time."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import open3d as o3d

from bufferx_o3d.io import as_points, write_point_cloud
from bufferx_o3d.sampling import voxel_down
from bufferx_o3d.transforms import as_transform, transform_points

VIEWER_MAX_POINTS = 2_000_000
"""the most points a :class:`MapBuilder` keeps by default: a map any point cloud viewer opens at once"""


class MapBuilder:
    """A map grown one scan at a time: each scan is voxel-downsampled, moved into the world frame by its
    ``T_world_sensor`` and added; the map is downsampled again whenever it has doubled since the last time, so
    memory follows the mapped area, not the number of scans. While the map has more than ``max_points`` points
    the voxel doubles (:attr:`voxel_size` says the voxel the map has)."""

    def __init__(self, voxel_size: float, max_points: int = VIEWER_MAX_POINTS) -> None:
        if not voxel_size > 0:
            raise ValueError(f"voxel_size must be positive, got {voxel_size}")
        if max_points < 1:
            raise ValueError(f"max_points must be positive, got {max_points}")
        self.voxel_size = float(voxel_size)
        self.max_points = int(max_points)
        self.scans = 0
        self._parts: list[np.ndarray] = []
        self._size = 0
        self._merged = 0

    def add(self, scan: Any, pose: np.ndarray) -> None:
        pts = voxel_down(as_points(scan, f"scan {self.scans}"), self.voxel_size)
        self._parts.append(transform_points(as_transform(pose, f"pose {self.scans}"), pts))
        self._size += len(pts)
        self.scans += 1
        if self._size > 2 * max(self._merged, 100_000):
            self._merge()

    def _merge(self) -> None:
        merged = voxel_down_parts(self._parts, self.voxel_size)
        while len(merged) > self.max_points:
            self.voxel_size *= 2
            merged = voxel_down(merged, self.voxel_size)
        self._parts, self._size, self._merged = [merged], len(merged), len(merged)

    def points(self) -> np.ndarray:
        """The map so far, ``(N, 3)`` in the world frame."""
        if not self._parts:
            raise ValueError("no scans to merge")
        self._merge()
        return self._parts[0]


def voxel_down_parts(parts: list[np.ndarray], voxel_size: float) -> np.ndarray:
    """``voxel_down(np.concatenate(parts), voxel_size)``, the same points in the same order, with less memory: the
    list ``parts`` is emptied, and each copy of the points (the parts, their concatenation shifted to the minimum
    corner, Open3D's) is dropped as soon as the next one exists, so that at most two are alive at a time, and only
    Open3D's while it downsamples (:func:`voxel_down` on the concatenation keeps four alive then: the parts, the
    concatenation, the shifted copy and Open3D's)."""
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    if not parts:
        raise ValueError("no points to downsample")
    # a new array even from one part, which a caller may still hold (points() returns the merged map)
    points = np.concatenate([np.asarray(part, dtype=np.float64).reshape(-1, 3) for part in parts])
    parts.clear()
    lo = points.min(axis=0)
    np.subtract(points, lo, out=points)  # voxel_down's ``points - lo``, in place
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    del points
    down = cloud.voxel_down_sample(voxel_size)
    del cloud
    return np.asarray(down.points) + lo


def merge_scans(scans: Sequence[Any], poses: Sequence[np.ndarray], voxel_size: float) -> np.ndarray:
    """All scans moved into the world frame by their ``T_world_sensor`` and voxel-downsampled together."""
    if len(scans) != len(poses):
        raise ValueError(f"{len(scans)} scans but {len(poses)} poses")
    if not scans:
        raise ValueError("no scans to merge")
    builder = MapBuilder(voxel_size, max_points=np.iinfo(np.int64).max)
    for scan, T in zip(scans, poses):
        builder.add(scan, T)
    return builder.points()


def write_map(path: str | Path, scans: Sequence[Any], poses: Sequence[np.ndarray], voxel_size: float) -> Path:
    """:func:`merge_scans` written to ``path`` (format by suffix, e.g. ``.ply``)."""
    return write_point_cloud(path, merge_scans(scans, poses, voxel_size))
