"""Merge registered scans into one voxel-downsampled map, all at once or one scan at a time."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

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
        pts = voxel_down(as_points(scan, f"scan {self.scans}"), self.voxel_size, voxel_order=True)
        self._parts.append(transform_points(as_transform(pose, f"pose {self.scans}"), pts))
        self._size += len(pts)
        self.scans += 1
        if self._size > 2 * max(self._merged, 100_000):
            self._merge()

    def _merge(self) -> None:
        # one copy of the points alive, and the voxels summed in numpy (Open3D's hash map takes ~240 bytes a point)
        merged = voxel_down(_take_all(self._parts), self.voxel_size, overwrite=True, voxel_order=True)
        while len(merged) > self.max_points:
            self.voxel_size *= 2
            merged = voxel_down(merged, self.voxel_size, voxel_order=True)
        self._parts, self._size, self._merged = [merged], len(merged), len(merged)

    def points(self) -> np.ndarray:
        """The map so far, ``(N, 3)`` in the world frame."""
        if not self._parts:
            raise ValueError("no scans to merge")
        self._merge()
        return self._parts[0]


def _take_all(parts: list[np.ndarray]) -> np.ndarray:
    """The concatenation of ``parts`` (always a new array, so the merged map a caller holds stays as it is), with
    the list emptied so that the parts can go before the concatenation is downsampled."""
    if not parts:
        raise ValueError("no points to downsample")
    points = np.concatenate([np.asarray(part, dtype=np.float64).reshape(-1, 3) for part in parts])
    parts.clear()
    return points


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
