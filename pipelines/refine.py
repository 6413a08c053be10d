"""Global-to-local refinement: polish a coarse pose (BUFFER-X, RANSAC) with ICP, for the pipelines.

Methods: generalized ICP (the default: the most accurate on simulated rooms, where point-to-point ICP slides
along walls) and point-to-plane ICP, both the registration's own coarse-to-fine ICP
(:func:`bufferx_o3d.refinement.coarse_to_fine_icp`, here on all voxels and without the registration's acceptance
tests); Open3D's point-to-point ICP; KISS-ICP's point-to-point ICP on its voxel hash map (robust Geman-McClure
kernel, as in KISS-ICP odometry; at home on LiDAR scans); and small_gicp's GICP when that package is installed.
Each runs a few stages with the correspondence distance shrinking from the bootstrapped local radius to 1.5 voxels
(:mod:`pipelines.scale`). The result is scored the same way whatever the method: Open3D's
``evaluate_registration`` on the voxelized clouds at the fine distance, so fitness, inlier RMSE and
correspondences are comparable across methods, and it comes with the 6x6 information matrix a pose graph needs.
"""

from __future__ import annotations

import importlib.util
import os
import time
from dataclasses import dataclass
from typing import Any, Literal, Optional

import numpy as np
import open3d as o3d
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.config import RefinementConfig
from bufferx_o3d.io import as_points, to_open3d
from bufferx_o3d.optional import require
from bufferx_o3d.refinement import Surface, coarse_to_fine_icp
from bufferx_o3d.transforms import as_transform
from bufferx_o3d.validation import MIN_POINTS

from .scale import RegistrationScale, compute_registration_scale

RefineMethod = Literal["kiss_icp", "point_to_point", "point_to_plane", "gicp", "small_gicp"]
reg = o3d.pipelines.registration


class PipelineRefinementConfig(BaseModel):
    """How to refine; the metric scale comes from bootstrapping, not from here."""

    model_config = ConfigDict(extra="forbid")

    method: RefineMethod = Field(
        "gicp", description="gicp by default: the most accurate on the simulated indoor pairs (see README)"
    )
    stages: int = Field(3, ge=1, description="ICP runs, correspondence distance coarse -> fine")
    max_iterations: int = Field(50, ge=1, description="ICP iterations per stage")
    num_threads: int = Field(1, ge=0, description="threads for KISS-ICP / small_gicp (0: all)")


@dataclass(frozen=True)
class Refinement:
    """A refined pose: Open3D's ``RegistrationResult`` plus its 6x6 information matrix."""

    result: o3d.pipelines.registration.RegistrationResult
    information: np.ndarray
    scale: RegistrationScale
    method: str
    seconds: float

    @property
    def transformation(self) -> np.ndarray:
        return np.asarray(self.result.transformation)


def small_gicp_available() -> bool:
    """Whether the optional ``small_gicp`` package can be imported."""
    return importlib.util.find_spec("small_gicp") is not None


def refine_registration(
    source: Any,
    target: Any,
    init: np.ndarray,
    config: Optional[PipelineRefinementConfig] = None,
    scale: Optional[RegistrationScale] = None,
) -> Refinement:
    """Refine ``init`` (a ``T_target_source``) by ICP of ``source`` onto ``target``.

    ``scale`` defaults to :func:`pipelines.scale.compute_registration_scale` of the pair; pass one to
    reuse it across many pairs of the same sensor. The information matrix is Open3D's
    ``get_information_matrix_from_point_clouds`` at the fine distance (rotation first, as GTSAM's
    Pose3 tangent space).
    """
    cfg = config or PipelineRefinementConfig()
    src = as_points(source, name="source", min_points=MIN_POINTS)
    tgt = as_points(target, name="target", min_points=MIN_POINTS)
    T = as_transform(init, name="init")
    if cfg.method == "small_gicp" and not small_gicp_available():
        raise ValueError("method 'small_gicp' needs the small_gicp package: pip install small_gicp")
    sc = scale or compute_registration_scale(src, tgt)
    start = time.perf_counter()
    src_down = to_open3d(src).voxel_down_sample(sc.voxel_size)
    tgt_down = to_open3d(tgt).voxel_down_sample(sc.voxel_size)
    if len(src_down.points) < MIN_POINTS or len(tgt_down.points) < MIN_POINTS:
        raise ValueError(f"fewer than {MIN_POINTS} points left after {sc.voxel_size:.3g} m voxelization")
    distances = sc.distances(cfg.stages)
    if cfg.method == "kiss_icp":
        T = _kiss_icp(src, tgt, T, sc.voxel_size, distances, cfg)
    elif cfg.method == "small_gicp":
        T = _small_gicp(src_down, tgt_down, T, sc.voxel_size, distances, cfg)
    else:
        T = _open3d_icp(src_down, tgt_down, T, sc.voxel_size, distances, cfg)
    T = as_transform(T, name=f"{cfg.method} result")
    result = reg.evaluate_registration(src_down, tgt_down, sc.fine_distance, T)
    information = reg.get_information_matrix_from_point_clouds(src_down, tgt_down, sc.fine_distance, T)
    return Refinement(
        result=result,
        information=np.asarray(information),
        scale=sc,
        method=cfg.method,
        seconds=time.perf_counter() - start,
    )


def _kiss_icp(
    src: np.ndarray, tgt: np.ndarray, T: np.ndarray, voxel: float, distances: list[float], cfg: PipelineRefinementConfig
) -> np.ndarray:
    """KISS-ICP: source at 1.5 voxels against a map of the target at 0.5 voxels (its own recipe)."""
    VoxelHashMap = require("kiss_icp.mapping", "refinement method 'kiss_icp'").VoxelHashMap
    Registration = require("kiss_icp.registration", "refinement method 'kiss_icp'").Registration
    voxel_down_sample = require("kiss_icp.voxelization", "refinement method 'kiss_icp'").voxel_down_sample

    local_map = VoxelHashMap(voxel_size=voxel, max_distance=np.inf, max_points_per_voxel=20)
    local_map.add_points(voxel_down_sample(tgt, 0.5 * voxel))
    points = voxel_down_sample(src, 1.5 * voxel)
    icp = Registration(
        max_num_iterations=cfg.max_iterations, convergence_criterion=1e-4, max_num_threads=cfg.num_threads
    )
    for d in distances:
        # KISS-ICP's odometry pairs a 3-sigma gate with a sigma-wide Geman-McClure kernel.
        T = icp.align_points_to_map(points, local_map, as_transform(T), max_correspondance_distance=d, kernel=d / 3.0)
    return T


def _open3d_icp(
    src: o3d.geometry.PointCloud,
    tgt: o3d.geometry.PointCloud,
    T: np.ndarray,
    voxel: float,
    distances: list[float],
    cfg: PipelineRefinementConfig,
) -> np.ndarray:
    """Open3D's point-to-point ICP, or the registration's own coarse-to-fine point-to-plane / generalized ICP
    (:func:`bufferx_o3d.refinement.coarse_to_fine_icp`: normals from the nearest voxels, non-planar neighbourhoods
    such as LiDAR rings left unpaired) on all voxels, without its acceptance tests: the pipelines judge the
    refined pose themselves (loop-closure rejection tests, pose-graph information)."""
    if cfg.method == "point_to_point":
        criteria = reg.ICPConvergenceCriteria(
            relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cfg.max_iterations
        )
        for d in distances:
            T = reg.registration_icp(
                src, tgt, d, T, reg.TransformationEstimationPointToPoint(), criteria
            ).transformation
        return np.asarray(T)
    core = RefinementConfig()
    src_pts, tgt_pts = np.asarray(src.points), np.asarray(tgt.points)
    target = Surface(tgt_pts, core.normal_neighbors, core.min_planarity)
    source = Surface(src_pts, core.normal_neighbors, core.min_planarity) if cfg.method == "gicp" else None
    T, _ = coarse_to_fine_icp(
        src_pts,
        target,
        np.asarray(T, dtype=np.float64),
        distances,
        source_surface=source,
        max_iterations=cfg.max_iterations,
        convergence=core.convergence,
    )
    return T


def _small_gicp(
    src: o3d.geometry.PointCloud,
    tgt: o3d.geometry.PointCloud,
    T: np.ndarray,
    voxel: float,
    distances: list[float],
    cfg: PipelineRefinementConfig,
) -> np.ndarray:
    import small_gicp

    threads = cfg.num_threads or os.cpu_count() or 1
    source, _ = small_gicp.preprocess_points(np.asarray(src.points), downsampling_resolution=voxel, num_threads=threads)
    target, target_tree = small_gicp.preprocess_points(
        np.asarray(tgt.points), downsampling_resolution=voxel, num_threads=threads
    )
    for d in distances:
        out = small_gicp.align(
            target,
            source,
            target_tree,
            init_T_target_source=T,
            registration_type="GICP",
            max_correspondence_distance=d,
            num_threads=threads,
            max_iterations=cfg.max_iterations,
        )
        T = np.asarray(out.T_target_source)
    return T
