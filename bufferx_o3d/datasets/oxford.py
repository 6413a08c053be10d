"""Oxford: NewerCollege (Ramezani et al.) sequences 01 and 07 (handheld) and 05 (quadruped), Ouster OS1-64.

Layout (as BUFFER-X reads it): ``<seq>/scans/<frame>.pcd`` and ``<seq>/poses_kitti.txt``. Pairs 5 m apart: the
campus is small, and three sequences give about as many pairs as MIT (Appendix B). Success: RTE < 2 m, RRE < 5 deg.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import SequencePairDataset, posed_sequence_pairs
from bufferx_o3d.io import PathLike
from bufferx_o3d.metrics import SuccessCriteria

SEQUENCES = ("01_short_experiments", "05_quad_with_dynamics", "07_parkland_mound")
CRITERIA = SuccessCriteria(rte=2.0, rre=5.0)
MIN_DISTANCE = 5.0


def load_oxford(
    root: PathLike, sequences: Optional[Sequence[str]] = None, min_distance: float = MIN_DISTANCE
) -> SequencePairDataset:
    """Oxford pairs under ``root`` (default sequences: :data:`SEQUENCES`)."""
    pairs = posed_sequence_pairs(
        "Oxford", Path(root), sequences, SEQUENCES, "scans", ".pcd", "poses_kitti.txt", min_distance
    )
    return SequencePairDataset("oxford", CRITERIA, pairs)
