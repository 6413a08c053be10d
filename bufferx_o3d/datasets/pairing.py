"""How test pairs are chosen from posed sequences.

The LiDAR benchmarks (KITTI after FCGF, and BUFFER-X's WOD, KAIST, TIERS, MIT, Oxford) all use one rule, walked
along each sequence: from the current frame ``a``, find the first frame within the next ``window`` frames that is
more than ``min_distance`` away; the pair is ``(a, that frame - 1)``, i.e. the farthest frame still within
``min_distance``; the walk continues after it. Pairs are therefore just under ``min_distance`` apart (the
3DFeat-Net wording says "at least 10 m"; the released FCGF code, whose 555 KITTI pairs on sequences 08-10 everyone
reports, takes the frame before). Two small departures, neither met on the standard data: a frame is never paired
with itself (when the very next frame is already farther), and frames missing from a sequence are stepped over
instead of ending the walk.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def select_pairs_by_distance(
    positions: np.ndarray, frames: Sequence[int], min_distance: float, window: int = 100
) -> list[tuple[int, int]]:
    """Frame pairs ``(a, b)`` of one sequence by the rule above.

    ``positions[k]`` is the sensor position of frame ``k``; only ``frames`` (frames that have a scan) are used.
    """
    if not min_distance > 0:
        raise ValueError(f"min_distance must be positive, got {min_distance}")
    if window < 2:
        raise ValueError(f"window must be at least 2 frames, got {window}")
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions: expected an (N, 3) array, got shape {pos.shape}")
    available = set(int(f) for f in frames)
    if not available:
        return []
    if max(available) >= len(pos) or min(available) < 0:
        raise ValueError(f"frames reach {max(available)} but there are only {len(pos)} positions")
    pairs = []
    current, last = min(available), max(available)
    while current <= last:
        if current not in available:
            current += 1
            continue
        ahead = pos[current : current + window]
        far = np.nonzero(np.linalg.norm(ahead - pos[current], axis=1) > min_distance)[0]
        if len(far) == 0:
            current += 1
            continue
        partner = current + int(far[0]) - 1
        if partner in available and partner != current:
            pairs.append((current, partner))
            current = partner + 1
        else:
            current += 1
    return pairs


def nearest_frame(positions: np.ndarray, point: np.ndarray) -> int:
    """Index of the position closest to ``point`` (pairs across two sensors of one platform)."""
    pos = np.asarray(positions, dtype=np.float64)
    return int(np.argmin(np.linalg.norm(pos - np.asarray(point, dtype=np.float64), axis=1)))
