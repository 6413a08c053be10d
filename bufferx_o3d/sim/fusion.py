"""Fragments: depth frames along a handheld path fused by TSDF, as 3DMatch and ScanNet++ build theirs."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from .raycast import RayCaster
from .sensors.depth_camera import DepthCamera


def fuse_fragment(
    caster: RayCaster,
    camera: DepthCamera,
    poses: list[np.ndarray],
    rng: np.random.Generator,
    voxel_size: float = 0.008,
    truncation_voxels: float = 4.0,
    min_weight: float = 2.0,
) -> np.ndarray:
    """Integrate one noisy depth frame per pose into a TSDF (``voxel_size`` m voxels), extract the surface
    points seen by at least ``min_weight`` frames, and express them in the frame of the first pose.
    Returns an ``(N, 3)`` float64 array in a canonical (sorted) order, so equal seeds give equal bytes."""
    if not poses:
        raise ValueError("a fragment needs at least one pose")
    if not isinstance(camera, DepthCamera):
        raise ValueError(f"TSDF fusion needs a depth camera, got {type(camera).__name__}")
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    device = o3c.Device("CPU:0")
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"),
        attr_dtypes=(o3c.float32, o3c.float32),
        attr_channels=((1), (1)),
        voxel_size=voxel_size,
        block_resolution=8,
        block_count=40_000,
        device=device,
    )
    K = o3c.Tensor(camera.intrinsics(), o3c.float64)
    depth_max = float(camera.max_range) + 0.1
    T0_inv = np.linalg.inv(poses[0])
    for T in poses:
        frame = camera.depth_image(caster, T, rng)
        if not np.any((frame > 0) & (frame < depth_max)):
            continue  # the camera saw nothing in range (facing open space or too close to a wall): no TSDF block
        depth = o3d.t.geometry.Image(o3c.Tensor(frame))
        # extrinsic of the first-frame coordinates, so the TSDF is built directly in the fragment frame
        extrinsic = o3c.Tensor(np.linalg.inv(T0_inv @ T), o3c.float64)
        blocks = grid.compute_unique_block_coordinates(
            depth, K, extrinsic, 1.0, depth_max, trunc_voxel_multiplier=truncation_voxels
        )
        if blocks.shape[0] == 0:
            continue
        grid.integrate(blocks, depth, K, extrinsic, 1.0, depth_max, trunc_voxel_multiplier=truncation_voxels)
    cloud = grid.extract_point_cloud(weight_threshold=min_weight)
    if "positions" not in cloud.point:
        return np.zeros((0, 3))
    pts = cloud.point.positions.numpy().astype(np.float64)
    return pts[np.lexsort((pts[:, 2], pts[:, 1], pts[:, 0]))]
