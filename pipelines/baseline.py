"""Open3D's FPFH + RANSAC global registration (its tutorial recipe), at the bootstrapped scale.

The classic baseline BUFFER-X replaces, with the same ``(source, target) -> RegistrationResult``
signature as :func:`bufferx_o3d.registration_bufferx`, so every pipeline can take either. The voxel
comes from :mod:`bufferx_o3d.pipelines.scale` instead of being hand-picked per dataset.
"""

from __future__ import annotations

from typing import Any, Optional

import open3d as o3d

from bufferx_o3d import fpfh
from bufferx_o3d.io import as_points
from bufferx_o3d.validation import MIN_POINTS

from .scale import RegistrationScale, compute_registration_scale


def registration_fpfh_ransac(
    source: Any,
    target: Any,
    scale: Optional[RegistrationScale] = None,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
    seed: Optional[int] = 0,
) -> o3d.pipelines.registration.RegistrationResult:
    """:func:`bufferx_o3d.fpfh.registration_fpfh_ransac` at the pair's bootstrapped voxel, with the mutual filter
    and the refinement's fine distance as the inlier distance.

    ``seed`` fixes Open3D's random generator for repeatable results (``None`` leaves it alone).
    """
    src = as_points(source, name="source", min_points=MIN_POINTS)
    tgt = as_points(target, name="target", min_points=MIN_POINTS)
    sc = scale or compute_registration_scale(src, tgt)
    return fpfh.registration_fpfh_ransac(
        src,
        tgt,
        sc.voxel_size,
        distance=sc.fine_distance,
        mutual_filter=True,
        max_iterations=max_iterations,
        confidence=confidence,
        seed=seed,
    )
