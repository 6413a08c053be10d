"""KITTI odometry (Geiger et al.) with the FCGF test protocol (after 3DFeat-Net): sequences 08-10, 10 m apart.

Layout: ``sequences/XX/velodyne/<frame>.bin`` (float32 x, y, z, intensity), ``poses/XX.txt`` (camera-0 poses) and
``sequences/XX/calib.txt`` (``Tr``: Velodyne -> camera 0), so ``T_world_velo = P_cam0 @ Tr``. As in FCGF, the
pose-derived ground truth is refined by point-to-point ICP (0.2 m, 200 iterations; KITTI's poses are off by
decimetres) and pair (08, 15, 58), known to be wrong, is dropped. Success: RTE < 2 m, RRE < 5 deg (Table A2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import open3d as o3d

from bufferx_o3d.datasets.base import (
    SequencePairDataset,
    require_dir,
    require_file,
    scan_frames,
    sequence_pairs,
)
from bufferx_o3d.io import PathLike, read_kitti_calib, read_poses, to_open3d
from bufferx_o3d.metrics import SuccessCriteria

SEQUENCES = ("08", "09", "10")
CRITERIA = SuccessCriteria(rte=2.0, rre=5.0)
MIN_DISTANCE = 10.0
EXCLUDED_PAIRS = frozenset({"08/15_58"})


def refine_with_icp(
    source: np.ndarray, target: np.ndarray, T_init: np.ndarray, max_distance: float = 0.2, iterations: int = 200
) -> np.ndarray:
    """Point-to-point ICP from ``T_init`` (FCGF's ground-truth refinement for KITTI)."""
    reg = o3d.pipelines.registration
    result = reg.registration_icp(
        to_open3d(source),
        to_open3d(target),
        max_distance,
        np.asarray(T_init, dtype=np.float64),
        reg.TransformationEstimationPointToPoint(),
        reg.ICPConvergenceCriteria(max_iteration=iterations),
    )
    return np.asarray(result.transformation).copy()


def load_kitti(
    root: PathLike,
    sequences: Optional[Sequence[str]] = None,
    min_distance: float = MIN_DISTANCE,
    refine_ground_truth: bool = True,
) -> SequencePairDataset:
    """KITTI odometry pairs under ``root`` (the folder holding ``sequences/`` and ``poses/``)."""
    root = require_dir(Path(root), "KITTI root")
    pairs = []
    for seq in SEQUENCES if sequences is None else sequences:
        seq_dir = require_dir(root / "sequences" / seq, f"KITTI sequence {seq!r}")
        Tr = read_kitti_calib(require_file(seq_dir / "calib.txt", "KITTI calibration"))
        poses = read_poses(require_file(root / "poses" / f"{seq}.txt", "KITTI poses"))
        scans = scan_frames(require_dir(seq_dir / "velodyne", "KITTI velodyne folder"), ".bin")
        pairs += [
            p
            for p in sequence_pairs(seq, scans, poses, min_distance, pose_of=lambda P, Tr=Tr: P @ Tr)
            if p.key not in EXCLUDED_PAIRS
        ]
    return SequencePairDataset("kitti", CRITERIA, pairs, refine=refine_with_icp if refine_ground_truth else None)
