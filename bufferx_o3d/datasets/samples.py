"""The two small real samples of ``../shared/data`` as registration pairs: the 3DMatch pair and KITTI scan 5
onto scan 0 (see that folder's README).

Success criteria are the paper's per modality (3DMatch: 0.3 m / 15 deg; KITTI: 2 m / 5 deg). The KITTI poses are
approximate (tens of centimetres), so RTE below that on this pair means nothing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import PathLike, read_point_cloud, read_poses
from .base import RegistrationPair, as_criteria

SAMPLE_MIRRORS = {"3dmatch-sample": "3dmatch-like", "kitti-sample": "kitti-like"}
"""The simulated preset that mirrors each sample (e.g. for a baseline's oracle voxel)."""


def load_shared_samples(root: PathLike) -> list[RegistrationPair]:
    """The samples present under ``root`` (``../shared/data``): ``3dmatch_pair/`` (``gt.txt`` maps source onto
    target) and ``kitti00_seq/`` (scan 5 onto scan 0). A missing sample folder is left out; ``root`` must exist."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"no folder of real samples at {root}")
    pairs = []
    m = root / "3dmatch_pair"
    if m.is_dir():
        pairs.append(
            RegistrationPair(
                "3dmatch-sample",
                "3dmatch_pair",
                read_point_cloud(m / "source.ply"),
                read_point_cloud(m / "target.ply"),
                np.loadtxt(m / "gt.txt"),
                as_criteria({"rte": 0.3, "rre": 15.0}),
            )
        )
    k = root / "kitti00_seq"
    if k.is_dir():
        poses = read_poses(k / "poses_velo.txt")  # p_scan0 = P_k p_scank
        pairs.append(
            RegistrationPair(
                "kitti-sample",
                "kitti00/5-0",
                read_point_cloud(k / "scan_000005.ply"),
                read_point_cloud(k / "scan_000000.ply"),
                poses[5],
                as_criteria({"rte": 2.0, "rre": 5.0}),
            )
        )
    return pairs
