"""Scan sequences on disk: a folder of scan files (KITTI ``velodyne/*.bin`` or any supported format) and
KITTI-style pose files (one row-major 3x4 ``T_world_sensor`` per line)."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Optional

import numpy as np

from bufferx_o3d import io
from bufferx_o3d.io import SUPPORTED_SUFFIXES, PathLike, read_point_cloud
from bufferx_o3d.transforms import as_transform


def list_scan_files(folder: PathLike) -> list[Path]:
    """Scan files of ``folder`` (or of its ``velodyne/`` subfolder, KITTI's layout) in name order."""
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"scan folder not found: {root}")
    if (root / "velodyne").is_dir():
        root = root / "velodyne"
    files = sorted(
        p
        for p in root.iterdir()
        if p.is_file() and p.suffix.lower() in SUPPORTED_SUFFIXES and p.suffix.lower() != ".txt"
    )
    if not files:
        raise ValueError(f"{root}: no scan files ({', '.join(s for s in SUPPORTED_SUFFIXES if s != '.txt')})")
    return files


def read_scan_folder(folder: PathLike, limit: Optional[int] = None, skip_unreadable: bool = False) -> list[np.ndarray]:
    """The first ``limit`` (default: all) scans of a folder, each ``(N, 3)`` in its sensor frame.

    ``skip_unreadable``: a corrupt, truncated or empty file is left out with a warning naming it (a long
    recording with one damaged file still maps) instead of raising; ``limit`` counts the scans kept.
    """
    if not skip_unreadable:
        return [read_point_cloud(p) for p in list_scan_files(folder)[:limit]]
    return [scan for _, scan in read_scan_folder_named(folder, limit)]


def read_scan_folder_named(folder: PathLike, limit: Optional[int] = None) -> list[tuple[Path, np.ndarray]]:
    """``(file, scan)`` of the first ``limit`` readable scans of a folder; unreadable files are skipped with a
    :class:`UserWarning` that names each (and says why)."""
    out = []
    for path in list_scan_files(folder):
        if limit is not None and len(out) >= limit:
            break
        try:
            out.append((path, read_point_cloud(path)))
        except (ValueError, OSError) as exc:
            warnings.warn(f"skipping unreadable scan {path}: {exc}", UserWarning, stacklevel=2)
    if not out:
        raise ValueError(f"{folder}: no readable scan files")
    return out


def read_poses(path: PathLike) -> list[np.ndarray]:
    """Poses from a KITTI-format text file (3x4 row-major per line), each checked to be rigid."""
    return [
        as_transform(T, name=f"{Path(path).name} line {k + 1}", atol=1e-2) for k, T in enumerate(io.read_poses(path))
    ]


def write_poses(path: PathLike, poses: list[np.ndarray]) -> Path:
    """Write poses in the KITTI format read by :func:`read_poses`."""
    return io.write_poses(path, np.stack([np.asarray(T, dtype=np.float64) for T in poses]))
