"""Heterogeneous-sensor pairs: source and target scans from two different LiDARs of one platform or site.

The paper pairs scans of the same place taken by different sensors (TIERS, HeLiPR) without spelling out a rule;
ours extends the distance rule: for sensors ``A`` and ``B`` (each unordered combination once), the
same-sensor pairs ``(a, a')`` of ``A`` (:func:`select_pairs_by_distance`) give source ``A:a`` and, as target,
the scan of ``B`` taken closest to where ``A:a'`` was. The ground truth needs the sensors' poses in one world frame.
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from bufferx_o3d.datasets.base import (
    Scan,
    SequencePair,
    require_file,
    resolve_sequences,
    scan_frames,
)
from bufferx_o3d.datasets.pairing import nearest_frame, select_pairs_by_distance
from bufferx_o3d.io import read_poses


def cross_sensor_pairs(
    prefix: str,
    folder: Path,
    sensors: Optional[Sequence[str]],
    scans_dir: str,
    suffix: str,
    poses_file: str,
    min_distance: float,
) -> list[SequencePair]:
    """Cross-sensor pairs of the sensor folders ``folder/<sensor>/{scans_dir, poses_file}``."""
    names = resolve_sequences(folder, sensors, None, lambda p: (p / poses_file).is_file(), f"{prefix} sensor")
    if len(names) < 2:
        raise ValueError(f"{folder}: heterogeneous pairs need at least two sensors, found {names}")
    data = {}
    for s in names:
        scans = scan_frames(folder / s / scans_dir, suffix)
        poses = read_poses(require_file(folder / s / poses_file, f"{prefix} poses of sensor {s}"))
        if len(poses) < max(scans) + 1:
            raise ValueError(f"{folder / s}: {len(poses)} poses but scans up to frame {max(scans)}")
        data[s] = (scans, poses)
    pairs = []
    for a, b in combinations(names, 2):
        scans_a, poses_a = data[a]
        scans_b, poses_b = data[b]
        frames_b = np.array(sorted(scans_b))
        for fa, fa2 in select_pairs_by_distance(poses_a[:, :3, 3], sorted(scans_a), min_distance):
            fb = int(frames_b[nearest_frame(poses_b[frames_b, :3, 3], poses_a[fa2, :3, 3])])
            pairs.append(
                SequencePair(
                    sequence=f"{prefix}{a}-{b}",
                    source=Scan(scans_a[fa], poses_a[fa], fa),
                    target=Scan(scans_b[fb], poses_b[fb], fb),
                    key=f"{prefix}{a}-{b}/{fa}_{fb}",
                )
            )
    return pairs
