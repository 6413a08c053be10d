"""Open3D's FPFH + RANSAC global registration (its tutorial recipe): the classical baseline, written once.

Voxel ``v``: normals within ``2v`` (30 neighbours), FPFH within ``5v`` (100 neighbours), RANSAC on feature matches
with an edge-length (0.9) and a distance checker. The benchmark, the validation of trained weights and the
pipelines' ``registration_fpfh_ransac`` all call these functions; they differ only in the arguments (mutual
filter, inlier distance, iterations), which each caller documents.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
import open3d as o3d

from .io import as_points, to_open3d
from .validation import MIN_POINTS

reg = o3d.pipelines.registration


def compute_fpfh(points: Any, voxel_size: float) -> tuple[o3d.geometry.PointCloud, reg.Feature]:
    """Normals (radius ``2v``, 30 neighbours) and FPFH features (radius ``5v``, 100 neighbours) of ``points``
    (already downsampled by the caller): the Open3D cloud with normals and its ``Feature``."""
    pcd = points if isinstance(points, o3d.geometry.PointCloud) else to_open3d(np.asarray(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0 * voxel_size, max_nn=30))
    fpfh = reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel_size, max_nn=100))
    return pcd, fpfh


def ransac_on_features(
    source: o3d.geometry.PointCloud,
    target: o3d.geometry.PointCloud,
    source_fpfh: reg.Feature,
    target_fpfh: reg.Feature,
    distance: float,
    mutual_filter: bool = True,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
) -> reg.RegistrationResult:
    """Open3D's RANSAC on feature matches: 3-point samples, edge-length (0.9) and distance checkers at
    ``distance``, which is also the inlier distance."""
    return reg.registration_ransac_based_on_feature_matching(
        source,
        target,
        source_fpfh,
        target_fpfh,
        mutual_filter,
        distance,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)],
        reg.RANSACConvergenceCriteria(max_iterations, confidence),
    )


def registration_fpfh_ransac(
    source: Any,
    target: Any,
    voxel_size: float,
    distance: Optional[float] = None,
    mutual_filter: bool = True,
    max_iterations: int = 100_000,
    confidence: float = 0.999,
    seed: Optional[int] = 0,
) -> reg.RegistrationResult:
    """Voxelize both clouds at ``voxel_size``, compute FPFH and run RANSAC (inlier ``distance``, default ``1.5v``).

    ``seed`` fixes Open3D's random generator for repeatable results (``None`` leaves it alone).
    """
    if seed is not None:
        o3d.utility.random.seed(seed)
    src = to_open3d(as_points(source, name="source", min_points=MIN_POINTS)).voxel_down_sample(voxel_size)
    tgt = to_open3d(as_points(target, name="target", min_points=MIN_POINTS)).voxel_down_sample(voxel_size)
    src, src_fpfh = compute_fpfh(src, voxel_size)
    tgt, tgt_fpfh = compute_fpfh(tgt, voxel_size)
    return ransac_on_features(
        src,
        tgt,
        src_fpfh,
        tgt_fpfh,
        1.5 * voxel_size if distance is None else distance,
        mutual_filter,
        max_iterations,
        confidence,
    )
