"""Overlap ratio of two clouds under a known relative pose."""

from __future__ import annotations

import numpy as np

from ..sampling import nearest_neighbours
from ..transforms import transform_points
from .voxel import voxel_downsample


def _share_near(query: np.ndarray, ref: np.ndarray, radius: float) -> float:
    return float((nearest_neighbours(ref, query, squared=True)[1][:, 0] <= radius**2).mean())


def compute_overlap(
    source: np.ndarray, target: np.ndarray, T: np.ndarray, voxel_size: float = 0.025, radius: float | None = None
) -> float:
    """Share of points with a counterpart within ``radius`` (default 1.5 voxels) after mapping ``source``
    by ``T``; both clouds are first voxelized at ``voxel_size``. The larger of the two directions is
    returned (source->target and target->source), as a pair is usable when either side is covered."""
    src = voxel_downsample(transform_points(T, source), voxel_size)
    tgt = voxel_downsample(np.asarray(target, dtype=np.float64), voxel_size)
    if len(src) == 0 or len(tgt) == 0:
        return 0.0
    r = 1.5 * voxel_size if radius is None else radius
    return max(_share_near(src, tgt, r), _share_near(tgt, src, r))
