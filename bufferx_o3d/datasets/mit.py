"""MIT: the ``10_14_acl_jackal`` sequence of Kimera-Multi (Tian et al.), a VLP-16 on a wheeled robot.

Layout (as BUFFER-X reads it): ``<seq>/scans/<frame>.pcd`` and ``<seq>/poses_kitti.txt``. Pairs 5 m apart: the
sparse VLP-16 scans rarely overlap enough at KITTI's 10 m (Appendix B). Success: RTE < 2 m, RRE < 5 deg.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import SequencePairDataset, posed_sequence_pairs
from bufferx_o3d.io import PathLike
from bufferx_o3d.metrics import SuccessCriteria

CRITERIA = SuccessCriteria(rte=2.0, rre=5.0)
MIN_DISTANCE = 5.0


def load_mit(
    root: PathLike, sequences: Optional[Sequence[str]] = None, min_distance: float = MIN_DISTANCE
) -> SequencePairDataset:
    """MIT pairs under ``root`` (default: every sequence folder with ``poses_kitti.txt``)."""
    pairs = posed_sequence_pairs("MIT", Path(root), sequences, None, "scans", ".pcd", "poses_kitti.txt", min_distance)
    return SequencePairDataset("mit", CRITERIA, pairs)
