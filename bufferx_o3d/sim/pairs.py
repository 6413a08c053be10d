"""Scan pairs and sequences with exact ground truth, and the paper's rules for choosing pairs."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class ScanPair:
    """Two clouds, each in its own sensor/fragment frame, and ``T_gt`` mapping ``source`` into ``target``'s
    frame: ``target ~ source @ T_gt[:3, :3].T + T_gt[:3, 3]``."""

    source: np.ndarray
    target: np.ndarray
    T_gt: np.ndarray
    overlap: float
    criteria: dict[str, float]
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass
class ScanSequence:
    """Scans in their sensor frames and the poses ``T_world_sensor`` at which they were taken."""

    scans: list[np.ndarray]
    poses: list[np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)


def overlap_ok(overlap: float, bounds: tuple[float, float]) -> bool:
    """Indoor rule: 3DMatch >= 0.3, 3DLoMatch 0.1-0.3, ScanNet++ iPhone >= 0.4 (``[lo, hi)``)."""
    lo, hi = bounds
    return lo <= overlap < hi


def pairs_by_distance(positions: np.ndarray, tau: float) -> list[tuple[int, int]]:
    """Outdoor rule (KITTI / 3DFeat-Net protocol): walk the sequence, pairing each kept frame with the
    first later frame at least ``tau`` metres away, which becomes the next kept frame."""
    if tau <= 0:
        raise ValueError(f"tau must be positive, got {tau}")
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    out, i = [], 0
    while i < len(pos) - 1:
        d = np.linalg.norm(pos[i + 1 :] - pos[i], axis=1)
        later = np.flatnonzero(d >= tau)
        if later.size == 0:
            break
        j = i + 1 + int(later[0])
        out.append((i, j))
        i = j
    return out
