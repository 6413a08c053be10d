"""KAIST: the ``KAIST05`` sequence of HeLiPR (Jung et al.), one folder per LiDAR, pairs 10 m apart.

Layout (KITTI-converted, as BUFFER-X reads it): ``<sensor>/velodyne/<frame>.bin`` (float32 x, y, z, intensity)
and ``<sensor>/poses.txt`` (LiDAR poses); the paper uses the Livox Avia, Aeva Aeries II and Ouster OS2-128.
``load_kaist_hetero`` pairs scans of two different sensors at nearby places (see
:func:`bufferx_o3d.datasets.hetero.cross_sensor_pairs`). Success: RTE < 2 m, RRE < 5 deg.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bufferx_o3d.datasets.base import SequencePairDataset, posed_sequence_pairs
from bufferx_o3d.datasets.hetero import cross_sensor_pairs
from bufferx_o3d.io import PathLike
from bufferx_o3d.metrics import SuccessCriteria

SENSORS = ("Avia", "Aeva", "Ouster")
CRITERIA = SuccessCriteria(rte=2.0, rre=5.0)
MIN_DISTANCE = 10.0


def load_kaist(
    root: PathLike, sensors: Optional[Sequence[str]] = None, min_distance: float = MIN_DISTANCE
) -> SequencePairDataset:
    """Same-sensor KAIST pairs under ``root`` (default: every sensor folder with ``poses.txt``)."""
    pairs = posed_sequence_pairs("KAIST", Path(root), sensors, None, "velodyne", ".bin", "poses.txt", min_distance)
    return SequencePairDataset("kaist", CRITERIA, pairs)


def load_kaist_hetero(
    root: PathLike, sensors: Optional[Sequence[str]] = None, min_distance: float = MIN_DISTANCE
) -> SequencePairDataset:
    """Cross-sensor KAIST pairs: the poses of all sensors must share HeLiPR's world frame."""
    pairs = cross_sensor_pairs("", Path(root), sensors, "velodyne", ".bin", "poses.txt", min_distance)
    return SequencePairDataset("kaist-hetero", CRITERIA, pairs)
