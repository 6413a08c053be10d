"""What every recording reader gives the commands: scans in order, streamed, with their timestamps when known.

A reader opens one recording (a folder of scans, a KITTI sequence, a ROS bag) and yields :class:`Frame` objects one
at a time, so that a long recording is never held in memory by the reader. :class:`Selection` picks the frames
(``--start``, ``--stride``, ``--frames``) before they are decoded. A scan that cannot be read (a corrupt file, a
malformed message, fewer than :data:`MIN_POINTS` points, a timestamp that is not later than the scan before) is
skipped with a :class:`UserWarning` that names it; a recording that cannot be read at all raises
:class:`RecordingError` (a ``ValueError``).
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from bufferx_o3d.validation import MIN_POINTS  # scans with fewer points are skipped


class RecordingError(ValueError):
    """A recording that cannot be read as asked: no point cloud topic, several and no topic chosen, no scans."""


@dataclass(frozen=True)
class Frame:
    """One scan of a recording: ``index`` counts the recording's scans from 0 (skipped ones included), ``name``
    says where it came from (a file, a bag message), ``timestamp`` is in seconds (``None`` when unknown) and
    ``points`` is ``(N, 3)`` float64 in the sensor frame; ``times`` each point's time within the sweep where the
    recording has per-point times (any unit; ``None`` otherwise), for deskewing."""

    index: int
    name: str
    timestamp: Optional[float]
    points: np.ndarray
    times: Optional[np.ndarray] = None


@dataclass(frozen=True)
class Selection:
    """Which scans to read: from ``start``, every ``stride``-th, at most ``count`` of them (``None``: all)."""

    start: int = 0
    stride: int = 1
    count: Optional[int] = None

    def __post_init__(self) -> None:
        if self.start < 0:
            raise ValueError(f"start must be 0 or more, got {self.start}")
        if self.stride < 1:
            raise ValueError(f"stride must be 1 or more, got {self.stride}")
        if self.count is not None and self.count < 1:
            raise ValueError(f"the number of frames must be 1 or more, got {self.count}")

    def indices(self, total: int) -> range:
        """The selected indices of a recording of ``total`` scans."""
        picked = range(self.start, total, self.stride)
        return picked if self.count is None else picked[: self.count]

    def describe(self) -> str:
        parts = [f"from {self.start}"] if self.start else []
        parts += [f"every {self.stride}"] if self.stride > 1 else []
        parts += [f"at most {self.count}"] if self.count is not None else []
        return ", ".join(parts) or "all"


class Recording(ABC):
    """A recording opened by a reader: :meth:`frames` streams its scans; :attr:`ground_truth` holds the poses
    ``T_world_sensor`` it ships with (by scan index), if any."""

    format: str = ""
    """the registry name of the reader (``folder``, ``kitti``, ``rosbag``)"""
    stamps_in_messages: bool = False
    """the scans' times are known only once each is read (a bag's message headers), not by :meth:`timestamp`"""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.ground_truth: Optional[dict[int, np.ndarray]] = None

    @abstractmethod
    def __len__(self) -> int:
        """Number of scans in the recording (before selection; unreadable ones included)."""

    @abstractmethod
    def _read(self, indices: range) -> Iterator[tuple[int, str, Optional[float], Optional[np.ndarray]]]:
        """``(index, name, timestamp, points or None when unreadable[, per-point times])`` of the scans at
        ``indices``, in order.
        An unreadable scan is reported (warned about) by the reader itself and comes back as ``None``."""

    def timestamp(self, index: int) -> Optional[float]:
        """The time of scan ``index`` (seconds) known before reading it, ``None`` when there is none."""
        return None

    def describe(self) -> str:
        """One line: what was opened (e.g. ``ROS 2 bag, topic /points, 120 scans``)."""
        return f"{self.format}, {len(self)} scans"

    def fingerprint(self) -> dict:
        """What identifies the recording's content for a cache: the files' names, sizes and times."""
        files = sorted(self.path.rglob("*")) if self.path.is_dir() else [self.path]
        return {
            "format": self.format,
            "path": str(self.path.resolve()),
            "files": [[str(p.relative_to(self.path.parent)), p.stat().st_size, p.stat().st_mtime_ns] for p in files],
        }

    def frames(self, selection: Selection = Selection()) -> Iterator[Frame]:
        """The selected scans, one at a time; unreadable ones, scans of fewer than :data:`MIN_POINTS` points and
        scans whose timestamp is not later than the last scan kept skipped with a warning naming them."""
        previous: Optional[Frame] = None
        for index, name, stamp, points, *times in self._read(selection.indices(len(self))):
            if points is None:
                continue
            if len(points) < MIN_POINTS:
                warnings.warn(f"skipping scan {name}: {len(points)} points (fewer than {MIN_POINTS})", UserWarning)
                continue
            if previous is not None and stamp is not None and previous.timestamp is not None:
                if stamp <= previous.timestamp:
                    warnings.warn(
                        f"skipping scan {name}: its timestamp {stamp:.6f} s is not after {previous.name} at "
                        f"{previous.timestamp:.6f} s",
                        UserWarning,
                    )
                    continue
            frame = Frame(index, name, stamp, points, times[0] if times else None)
            previous = frame
            yield frame
