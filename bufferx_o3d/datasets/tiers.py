"""TIERS (Qingqing et al.): indoor LiDAR sequences recorded on a cart by several LiDARs at once.

Layout (as BUFFER-X reads it): ``<seq>/<sensor>/scans/<frame>.pcd`` and ``<seq>/<sensor>/poses_kitti.txt``;
sequences ``tiers_indoor06, 08, 09, 10, 11`` (``07`` shares ``06``'s room and is left out); sensors Velodyne
VLP-16, Ouster OS1-64, OS0-128. Pairs 2 m apart (BUFFER-X's choice for these rooms). ``load_tiers_hetero``
pairs different sensors of a sequence (:mod:`bufferx_o3d.datasets.hetero`). Success: RTE < 2 m, RRE < 5 deg.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import SequencePairDataset, posed_sequence_pairs, resolve_sequences
from bufferx_o3d.datasets.hetero import cross_sensor_pairs
from bufferx_o3d.io import PathLike
from bufferx_o3d.metrics import SuccessCriteria

SEQUENCES = ("tiers_indoor06", "tiers_indoor08", "tiers_indoor09", "tiers_indoor10", "tiers_indoor11")
CRITERIA = SuccessCriteria(rte=2.0, rre=5.0)
MIN_DISTANCE = 2.0
POSES = "poses_kitti.txt"


def _sequences(root: Path, sequences: Optional[Sequence[str]]) -> list[str]:
    return resolve_sequences(root, sequences, SEQUENCES, lambda p: True, "TIERS")


def load_tiers(
    root: PathLike, sequences: Optional[Sequence[str]] = None, min_distance: float = MIN_DISTANCE
) -> SequencePairDataset:
    """Same-sensor TIERS pairs under ``root`` (every sensor folder of each sequence)."""
    root = Path(root)
    pairs = []
    for seq in _sequences(root, sequences):
        pairs += posed_sequence_pairs(
            f"TIERS {seq}", root / seq, None, None, "scans", ".pcd", POSES, min_distance, prefix=f"{seq}/"
        )
    return SequencePairDataset("tiers", CRITERIA, pairs)


def load_tiers_hetero(
    root: PathLike, sequences: Optional[Sequence[str]] = None, min_distance: float = MIN_DISTANCE
) -> SequencePairDataset:
    """Cross-sensor TIERS pairs (the sensors' poses of a sequence must share one world frame)."""
    root = Path(root)
    pairs = []
    for seq in _sequences(root, sequences):
        pairs += cross_sensor_pairs(f"{seq}/", root / seq, None, "scans", ".pcd", POSES, min_distance)
    return SequencePairDataset("tiers-hetero", CRITERIA, pairs)
