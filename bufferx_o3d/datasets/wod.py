"""Waymo Open Dataset converted to KITTI format (protocol of Liu et al., CVPR 2024), pairs 10 m apart.

Layout: ``sequences/<seq>/scans/<frame>.bin`` (float32 x, y, z: three values per point, not KITTI's four) and
``sequences/<seq>/poses.txt`` (LiDAR poses, one KITTI line per frame). Success: RTE < 2 m, RRE < 5 deg.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import SequencePairDataset, posed_sequence_pairs, require_dir
from bufferx_o3d.io import PathLike, read_bin_scan
from bufferx_o3d.metrics import SuccessCriteria

CRITERIA = SuccessCriteria(rte=2.0, rre=5.0)
MIN_DISTANCE = 10.0


def load_wod(
    root: PathLike, sequences: Optional[Sequence[str]] = None, min_distance: float = MIN_DISTANCE
) -> SequencePairDataset:
    """WOD pairs under ``root`` (the folder holding ``sequences/``; default: every sequence found)."""
    seq_root = require_dir(Path(root) / "sequences", "WOD sequences folder")
    pairs = posed_sequence_pairs("WOD", seq_root, sequences, None, "scans", ".bin", "poses.txt", min_distance)
    return SequencePairDataset("wod", CRITERIA, pairs, reader=partial(read_bin_scan, columns=3))
