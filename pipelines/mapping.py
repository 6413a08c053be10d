"""Merge registered scans into one voxel-downsampled map."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from bufferx_o3d.io import as_points, write_point_cloud
from bufferx_o3d.sampling import voxel_down
from bufferx_o3d.transforms import as_transform, transform_points


def merge_scans(scans: Sequence[Any], poses: Sequence[np.ndarray], voxel_size: float) -> np.ndarray:
    """All scans moved into the world frame by their ``T_world_sensor`` and voxel-downsampled together."""
    if len(scans) != len(poses):
        raise ValueError(f"{len(scans)} scans but {len(poses)} poses")
    if not scans:
        raise ValueError("no scans to merge")
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    world = [
        transform_points(as_transform(T, f"pose {k}"), voxel_down(as_points(s, f"scan {k}"), voxel_size))
        for k, (s, T) in enumerate(zip(scans, poses))
    ]
    return voxel_down(np.concatenate(world), voxel_size)


def write_map(path: str | Path, scans: Sequence[Any], poses: Sequence[np.ndarray], voxel_size: float) -> Path:
    """:func:`merge_scans` written to ``path`` (format by suffix, e.g. ``.ply``)."""
    return write_point_cloud(path, merge_scans(scans, poses, voxel_size))
