"""A user's own data: a folder of scans and a poses file, pairs by distance or listed explicitly.

Layout: ``<root>/<scans>/`` holds the scans in any format :func:`bufferx_o3d.io.read_point_cloud` reads, ordered
by name (numerically when the names are numbers); ``<root>/<poses>`` has one pose ``T_world_sensor`` per scan, in
the same order (KITTI lines of 12 numbers, or 16). Pairs come from ``pairs_file`` (lines ``i j``, 0-based scan
indices) or else from the distance rule with ``min_distance``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

from bufferx_o3d.datasets.base import (
    Scan,
    SequencePair,
    SequencePairDataset,
    as_criteria,
    require_dir,
    require_file,
)
from bufferx_o3d.datasets.pairing import select_pairs_by_distance
from bufferx_o3d.io import SUPPORTED_SUFFIXES, PathLike, read_poses

DEFAULT_CRITERIA = {"rte": 2.0, "rre": 5.0}
"""The outdoor LiDAR criteria of Table A2; indoor data wants e.g. ``{'rte': 0.3, 'rre': 15.0}``."""


def _scan_files(folder: Path) -> list[Path]:
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SUPPORTED_SUFFIXES]
    if not files:
        raise FileNotFoundError(f"no scans ({', '.join(SUPPORTED_SUFFIXES)}) in {folder}")
    numeric = all(p.stem.isdigit() for p in files)
    return sorted(files, key=(lambda p: int(p.stem)) if numeric else (lambda p: p.name))


def _read_pairs(path: Path, n: int) -> list[tuple[int, int]]:
    pairs = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        parts = line.split()
        if len(parts) < 2 or not all(x.isdigit() for x in parts[:2]):
            raise ValueError(f"{path}:{lineno}: expected two scan indices 'i j', got {line.strip()!r}")
        i, j = int(parts[0]), int(parts[1])
        if i >= n or j >= n or i == j:
            raise ValueError(f"{path}:{lineno}: pair {i} {j} is invalid for {n} scans (0-based, distinct)")
        pairs.append((i, j))
    if not pairs:
        raise ValueError(f"{path}: no pairs listed")
    return pairs


def load_generic(
    root: PathLike,
    scans: str = "scans",
    poses: str = "poses.txt",
    min_distance: float = 10.0,
    criteria: Any = None,
    pairs_file: Optional[str] = None,
    name: str = "generic",
) -> SequencePairDataset:
    """Pairs of the scans in ``root/scans`` posed by ``root/poses`` (see the module docstring)."""
    root = require_dir(Path(root), f"{name} root")
    files = _scan_files(require_dir(root / scans, f"{name} scan folder"))
    P = read_poses(require_file(root / poses, f"{name} poses"))
    if len(P) != len(files):
        raise ValueError(f"{root / poses}: {len(P)} poses for {len(files)} scans in {root / scans}; need one each")
    if pairs_file is not None:
        index_pairs = _read_pairs(require_file(root / pairs_file, f"{name} pairs file"), len(files))
    else:
        index_pairs = select_pairs_by_distance(P[:, :3, 3], range(len(files)), min_distance)
    pairs = [SequencePair(name, Scan(files[i], P[i], i), Scan(files[j], P[j], j), f"{i}_{j}") for i, j in index_pairs]
    return SequencePairDataset(name, as_criteria(DEFAULT_CRITERIA if criteria is None else criteria), pairs)
