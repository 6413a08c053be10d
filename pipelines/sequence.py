"""Scan sequences on disk: a folder of scan files (KITTI ``velodyne/*.bin`` or any supported format), and the files
of poses and pose graphs the pipelines write and read:

* KITTI: one row-major 3x4 ``T_world_sensor`` per line;
* TUM: ``timestamp tx ty tz qx qy qz qw`` per line (what ``evo`` and most SLAM tools read);
* g2o: ``VERTEX_SE3:QUAT`` / ``EDGE_SE3:QUAT`` lines of a pose graph, as g2o, GTSAM's ``readG2o`` and most
  pose-graph back ends read it.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional, Sequence

import numpy as np

from bufferx_o3d import io
from bufferx_o3d.io import SUPPORTED_SUFFIXES, PathLike, read_point_cloud
from bufferx_o3d.transforms import as_transform, make_transform, quaternion_from_rotation, rotation_from_quaternion


def list_scan_files(folder: PathLike) -> list[Path]:
    """Scan files of ``folder`` (or of its ``velodyne/`` subfolder, KITTI's layout) in natural order: the numbers in
    the names compared as numbers (``full2`` before ``full10``, as KISS-ICP and file managers sort)."""
    root = Path(folder)
    if not root.is_dir():
        raise FileNotFoundError(f"scan folder not found: {root}")
    if (root / "velodyne").is_dir():
        root = root / "velodyne"
    files = sorted(
        (
            p
            for p in root.iterdir()
            if p.is_file() and p.suffix.lower() in SUPPORTED_SUFFIXES and p.suffix.lower() != ".txt"
        ),
        key=natural_key,
    )
    if not files:
        raise ValueError(f"{root}: no scan files ({', '.join(s for s in SUPPORTED_SUFFIXES if s != '.txt')})")
    return files


def natural_key(path: PathLike) -> tuple:
    """Sort key of a file name with its runs of digits compared as numbers (``scan9`` < ``scan10``), then the name
    itself (``01`` and ``1`` keep one order)."""
    name = Path(path).name
    parts = re.split(r"(\d+)", name.lower())  # text, digits, text, ...: the same kind at each position
    return tuple(int(p) if k % 2 else p for k, p in enumerate(parts)), name


EPOCH_SECONDS = (1e9, 1e10)
"""integer file names read as times: seconds since 1970 from 2001-09-09 to 2286, or the same in ms, us or ns"""
_STAMP = re.compile(r"\d+(\.\d+)?")


def stamp_from_name(path: PathLike) -> Optional[float]:
    """The time (seconds) a scan file's name gives, or ``None`` when it is no time.

    The name without its extension must be a number: with a decimal point it is seconds (``1689012345.123456.pcd``,
    ``12.500.pcd``); an integer is a time only where it reads as a date since 1970 in seconds, milliseconds,
    microseconds or nanoseconds (:data:`EPOCH_SECONDS`: ``1689012345.pcd``, ``1689012345123456789.bin`` ->
    1689012345.123456789 s). A frame counter (``000001.bin``, ``full12.pcd``) is no time."""
    stem = Path(path).stem
    if not _STAMP.fullmatch(stem):
        return None
    if "." in stem:
        return float(stem)
    value = int(stem)
    for scale in (1, 10**3, 10**6, 10**9):
        if EPOCH_SECONDS[0] * scale <= value < EPOCH_SECONDS[1] * scale:
            return value / scale
    return None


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
    for path, scan in iter_scan_files(list_scan_files(folder)):
        if limit is not None and len(out) >= limit:
            break
        if scan is not None:
            out.append((path, scan))
    if not out:
        raise ValueError(f"{folder}: no readable scan files")
    return out


def iter_scan_files(files: Iterable[Path]) -> Iterator[tuple[Path, Optional[np.ndarray]]]:
    """``(file, scan)`` of each file in turn, read only when asked for (a long folder streams); an unreadable file
    gives ``None`` and a :class:`UserWarning` that names it and says why."""
    for path, scan, _ in iter_timed_scan_files(files):
        yield path, scan


def iter_timed_scan_files(
    files: Iterable[Path],
) -> Iterator[tuple[Path, Optional[np.ndarray], Optional[np.ndarray]]]:
    """:func:`iter_scan_files` with each scan's per-point times (``.pcd`` / ``.ply`` scans that have a time field,
    :func:`bufferx_o3d.io.read_timed_point_cloud`; ``None`` otherwise): ``(file, scan, times)``."""
    for path in files:
        try:
            scan, times = io.read_timed_point_cloud(path)
        except (ValueError, OSError) as exc:
            why = str(exc).removeprefix(f"{path}: ")  # the reader's message names the file too
            warnings.warn(f"skipping unreadable scan {path}: {why}", UserWarning, stacklevel=2)
            scan, times = None, None
        yield path, scan, times


def read_poses(path: PathLike) -> list[np.ndarray]:
    """Poses from a KITTI-format text file (3x4 row-major per line), each checked to be rigid."""
    return [
        as_transform(T, name=f"{Path(path).name} line {k + 1}", atol=1e-2) for k, T in enumerate(io.read_poses(path))
    ]


def write_poses(path: PathLike, poses: list[np.ndarray]) -> Path:
    """Write poses in the KITTI format read by :func:`read_poses`."""
    return io.write_poses(path, np.stack([np.asarray(T, dtype=np.float64) for T in poses]))


def write_tum(path: PathLike, timestamps: Sequence[float], poses: Sequence[np.ndarray]) -> Path:
    """Write poses in the TUM format: ``timestamp tx ty tz qx qy qz qw`` per line (seconds, metres, unit
    quaternion with ``w >= 0``), the format ``evo`` reads with ``read_tum_trajectory_file``."""
    if len(timestamps) != len(poses):
        raise ValueError(f"{len(timestamps)} timestamps but {len(poses)} poses")
    rows = []
    for k, (t, T) in enumerate(zip(timestamps, poses)):
        T = as_transform(T, name=f"pose {k}")
        w, x, y, z = quaternion_from_rotation(T[:3, :3])
        rows.append([float(t), *T[:3, 3], x, y, z, w])
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(p, np.asarray(rows, dtype=np.float64).reshape(-1, 8), fmt="%.9f")
    return p


def read_tum(path: PathLike) -> tuple[np.ndarray, list[np.ndarray]]:
    """``(timestamps, poses)`` of a TUM file (``#`` comments and blank lines allowed)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"TUM trajectory not found: {p}")
    stamps, poses = [], []
    for lineno, line in enumerate(p.read_text().splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        try:
            vals = [float(v) for v in line.replace(",", " ").split()]
        except ValueError:
            raise ValueError(f"{p}:{lineno}: not a line of numbers: {line.strip()[:60]!r}") from None
        if len(vals) != 8 or not np.isfinite(vals).all():
            raise ValueError(f"{p}:{lineno}: a TUM pose is 8 finite numbers (t tx ty tz qx qy qz qw), got {len(vals)}")
        t, tx, ty, tz, qx, qy, qz, qw = vals
        stamps.append(t)
        poses.append(make_transform(rotation_from_quaternion([qw, qx, qy, qz]), [tx, ty, tz]))
    if not poses:
        raise ValueError(f"{p}: no poses in the file")
    return np.asarray(stamps), poses


def read_trajectory(path: PathLike) -> tuple[Optional[np.ndarray], list[np.ndarray]]:
    """``(timestamps or None, poses)`` of a KITTI (12 numbers a line) or TUM (8 numbers a line) pose file."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"trajectory file not found: {p}")
    first = next((ln for ln in p.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")), "")
    if len(first.replace(",", " ").split()) == 8:
        return read_tum(p)
    return None, read_poses(p)


@dataclass
class Track:
    """The scans a run kept of one recording: their indices, names, timestamps and odometry poses."""

    indices: list[int] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    timestamps: list[Optional[float]] = field(default_factory=list)
    odometry: list[np.ndarray] = field(default_factory=list)

    def add(self, frame: Any, pose: np.ndarray) -> None:
        """Keep ``frame`` (a :class:`.readers.Frame`) with its odometry ``pose``."""
        self.indices.append(frame.index)
        self.names.append(frame.name)
        self.timestamps.append(frame.timestamp)
        self.odometry.append(pose)

    def times(self) -> list[float]:
        """The scans' timestamps, or their indices when the recording has none (TUM needs a time per pose)."""
        if any(t is None for t in self.timestamps):
            return [float(k) for k in self.indices]
        return [float(t) for t in self.timestamps]

    @property
    def timed(self) -> bool:
        return bool(self.timestamps) and all(t is not None for t in self.timestamps)


def associate_trajectory(
    stamps: Optional[np.ndarray], poses: list[np.ndarray], track: Track, source: str
) -> list[np.ndarray]:
    """The pose of ``(stamps, poses)`` (a trajectory file, :func:`read_trajectory`) for each scan of ``track``: by
    timestamp when both have them (the nearest, within half the file's median period), else by scan index.
    Raises ``ValueError`` naming ``source`` and the first scan without a pose."""
    if stamps is not None and track.timed:
        stamps = np.asarray(stamps, dtype=np.float64)
        period = float(np.median(np.abs(np.diff(stamps)))) if len(stamps) > 1 else 1.0
        order = np.argsort(stamps, kind="stable")
        sorted_stamps, times = stamps[order], np.asarray(track.times())
        right = np.clip(np.searchsorted(sorted_stamps, times), 0, len(stamps) - 1)
        left = np.clip(right - 1, 0, len(stamps) - 1)
        nearest = np.where(np.abs(sorted_stamps[left] - times) <= np.abs(sorted_stamps[right] - times), left, right)
        far = np.flatnonzero(np.abs(sorted_stamps[nearest] - times) > 0.5 * period)
        if len(far):
            k = int(far[0])
            raise ValueError(f"{source}: no ground-truth pose near scan {track.names[k]} at {times[k]:.6f} s")
        return [poses[int(order[k])] for k in nearest]
    if max(track.indices) >= len(poses):
        raise ValueError(f"{source}: {len(poses)} poses, but scan {max(track.indices)} is used")
    return [poses[k] for k in track.indices]


def write_g2o(
    path: PathLike,
    poses: dict[int, np.ndarray],
    edges: Iterable[tuple[int, int, np.ndarray, np.ndarray]],
    fixed: Sequence[int] = (0,),
) -> Path:
    """Write a pose graph in g2o's text format: a ``VERTEX_SE3:QUAT`` per node (``T_world_node``), an
    ``EDGE_SE3:QUAT`` per edge ``(i, j, T_i_j, information)`` (the pose of ``j`` in ``i``'s frame; information
    6x6 with rotation first, as in GTSAM and Open3D, reordered to g2o's translation first) and ``FIX`` lines."""
    lines = []
    for node, T in poses.items():
        T = as_transform(T, name=f"node {node}")
        w, x, y, z = quaternion_from_rotation(T[:3, :3])
        lines.append(f"VERTEX_SE3:QUAT {int(node)} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], x, y, z, w)))
    order = [3, 4, 5, 0, 1, 2]  # g2o: x y z then rotation
    for i, j, T, info in edges:
        T = as_transform(T, name=f"edge ({i}, {j})")
        info = np.asarray(info, dtype=np.float64)[np.ix_(order, order)]
        w, x, y, z = quaternion_from_rotation(T[:3, :3])
        upper = info[np.triu_indices(6)]
        lines.append(
            f"EDGE_SE3:QUAT {int(i)} {int(j)} "
            + " ".join(f"{v:.9f}" for v in (*T[:3, 3], x, y, z, w))
            + " "
            + " ".join(f"{v:.9g}" for v in upper)
        )
    lines += [f"FIX {int(node)}" for node in fixed]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(lines) + "\n")
    return p
