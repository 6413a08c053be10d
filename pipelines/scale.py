"""The metric scale of a pair of scans, taken from BUFFER-X's geometric bootstrapping (Sec. 4.1).

Refinement, the FPFH baseline and the pose-graph pipelines never ask the user for a voxel size or a
correspondence distance: they read them off :func:`bufferx_o3d.bootstrapping.estimate`.

* ``voxel_size``: the bootstrapped voxel, but at least a fifth of the local-scale radius. On indoor
  RGB-D fragments the two agree (3DMatch pair: 0.018 m voxel, 0.118 m local radius -> 0.024 m); on
  LiDAR scans the sphericity rule gives ~2 cm (HDL-64E: 0.023 m), far finer than ICP needs, while the
  density-aware local radius (2.26 m) gives the usual ~0.45 m.
* ``coarse_distance``: the local-scale radius, the extent of the smallest patches BUFFER-X matched,
  so a pose that BUFFER-X got right is within it.
* ``fine_distance``: 1.5 voxels, where the last ICP stage and the honest fitness / RMSE are evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

import numpy as np

from bufferx_o3d.bootstrapping import estimate
from bufferx_o3d.config import BootstrappingConfig
from bufferx_o3d.io import as_points
from bufferx_o3d.refinement import correspondence_distances
from bufferx_o3d.validation import MIN_POINTS

LOCAL_RADIUS_VOXELS = 5.0
FINE_DISTANCE_VOXELS = 1.5


@dataclass(frozen=True)
class RegistrationScale:
    """Voxel size and the coarse / fine correspondence distances (metres) for one pair of scans."""

    voxel_size: float
    coarse_distance: float
    fine_distance: float

    def distances(self, stages: int) -> list[float]:
        """``stages`` correspondence distances, geometric from coarse to fine."""
        if stages < 1:
            raise ValueError(f"stages must be at least 1, got {stages}")
        return correspondence_distances(self.coarse_distance, self.fine_distance, stages)


def scale_from_bootstrap(voxel_size: float, radii: dict[str, float]) -> RegistrationScale:
    """A :class:`RegistrationScale` from a bootstrapped voxel and radii (e.g. a ``BufferXResult``'s)."""
    if not np.isfinite(voxel_size) or voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    if "local" not in radii:
        raise ValueError(f"radii need a 'local' scale, got {sorted(radii)}")
    local = float(radii["local"])
    voxel = max(float(voxel_size), local / LOCAL_RADIUS_VOXELS)
    fine = FINE_DISTANCE_VOXELS * voxel
    return RegistrationScale(voxel_size=voxel, coarse_distance=max(local, fine), fine_distance=fine)


def compute_registration_scale(
    source: Any, target: Any, config: Optional[BootstrappingConfig] = None, seed: int = 0
) -> RegistrationScale:
    """Bootstrap the scale of a pair of clouds (any input :func:`bufferx_o3d.io.as_points` accepts)."""
    src = as_points(source, name="source", min_points=MIN_POINTS)
    tgt = as_points(target, name="target", min_points=MIN_POINTS)
    boot = estimate(
        src - src.mean(axis=0), tgt - tgt.mean(axis=0), config or BootstrappingConfig(), rng=np.random.default_rng(seed)
    )
    return scale_from_bootstrap(boot.voxel_size, boot.radii)
