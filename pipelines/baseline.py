"""Open3D's FPFH + RANSAC global registration (its tutorial recipe), at the bootstrapped scale.

The classic baseline BUFFER-X replaces, with the same ``(source, target) -> RegistrationResult``
signature as :func:`bufferx_o3d.registration_bufferx`, so every pipeline can take either. The voxel
comes from :mod:`pipelines.scale` instead of being hand-picked per dataset.
"""

from __future__ import annotations

from typing import Any, Optional

import open3d as o3d

from bufferx_o3d.io import as_points, to_open3d

from .scale import RegistrationScale, compute_registration_scale

reg = o3d.pipelines.registration


def compute_fpfh(points: Any, voxel_size: float) -> tuple[o3d.geometry.PointCloud, reg.Feature]:
    """Voxelize, estimate normals (radius 2 v) and FPFH (radius 5 v), as in Open3D's tutorial."""
    pcd = to_open3d(as_points(points)).voxel_down_sample(voxel_size)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel_size, max_nn=30))
    fpfh = reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel_size, max_nn=100))
    return pcd, fpfh


def registration_fpfh_ransac(
    source: Any,
    target: Any,
    scale: Optional[RegistrationScale] = None,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
    seed: Optional[int] = 0,
) -> reg.RegistrationResult:
    """FPFH features matched by RANSAC (mutual filter, edge-length and distance checkers).

    ``seed`` fixes Open3D's random generator for repeatable results (``None`` leaves it alone).
    """
    src = as_points(source, name="source", min_points=10)
    tgt = as_points(target, name="target", min_points=10)
    sc = scale or compute_registration_scale(src, tgt)
    if seed is not None:
        o3d.utility.random.seed(seed)
    src_down, src_fpfh = compute_fpfh(src, sc.voxel_size)
    tgt_down, tgt_fpfh = compute_fpfh(tgt, sc.voxel_size)
    distance = sc.fine_distance
    return reg.registration_ransac_based_on_feature_matching(
        src_down, tgt_down, src_fpfh, tgt_fpfh, True, distance,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)],
        reg.RANSACConvergenceCriteria(max_iterations, confidence),
    )
