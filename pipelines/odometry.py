"""LiDAR odometry for a sequence of scans with KISS-ICP's own pipeline (``kiss_icp.kiss_icp.KissICP``)."""

from __future__ import annotations

from typing import Any, Iterable, Optional

import numpy as np

from bufferx_o3d.io import as_points
from bufferx_o3d.optional import require
from bufferx_o3d.transforms import as_transform

KISS_MAX_RANGE = 100.0


def default_kiss_config(first_scan: Any, num_threads: int = 1):
    """KISS-ICP's defaults (100 m range, 1 m voxel), shrunk for sensors that see less far.

    ``max_range`` is the farthest return of ``first_scan``, capped at KISS-ICP's 100 m, and the voxel
    KISS-ICP's usual ``max_range / 100``; deskewing is off because plain point arrays carry no
    timestamps. (Capping matters: on simulated streets the 1.2 m voxel of a 120 m HDL-64E return
    drifted 12 m over 60 m where KISS-ICP's own 1 m gave 0.2 m.)
    """
    KISSConfig = require("kiss_icp.config", "KISS-ICP odometry").KISSConfig

    pts = as_points(first_scan, name="first scan", min_points=10)
    max_range = min(float(np.linalg.norm(pts, axis=1).max()), KISS_MAX_RANGE)
    if max_range <= 0:
        raise ValueError("first scan: all points are at the sensor origin")
    config = KISSConfig()
    config.data.max_range = max_range
    config.data.min_range = 0.0
    config.data.deskew = False
    config.mapping.voxel_size = max_range / 100.0
    config.registration.max_num_threads = num_threads
    return config


class KissOdometry:
    """Frame-to-map odometry: feed scans in order, get ``T_world_sensor`` with the first scan at the origin."""

    def __init__(self, config: Any = None) -> None:
        self._config = config
        self._pipeline = None

    def register(self, scan: Any) -> np.ndarray:
        """Register the next scan (sensor frame) and return its pose."""
        KissICP = require("kiss_icp.kiss_icp", "KISS-ICP odometry").KissICP

        pts = as_points(scan, name="scan", min_points=10)
        if self._pipeline is None:
            self._pipeline = KissICP(self._config or default_kiss_config(pts))
        self._pipeline.register_frame(pts, np.empty(0))
        return as_transform(self._pipeline.last_pose, name="KISS-ICP pose")


def compute_odometry(scans: Iterable[Any], config: Optional[Any] = None) -> list[np.ndarray]:
    """Poses ``T_world_sensor`` of every scan by KISS-ICP (``config``: a ``kiss_icp`` ``KISSConfig``)."""
    odometry = KissOdometry(config)
    poses = [odometry.register(scan) for scan in scans]
    if not poses:
        raise ValueError("no scans given")
    return poses
