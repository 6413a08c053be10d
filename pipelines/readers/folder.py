"""A folder of scan files (``.ply .pcd .xyz .bin .npy ...``, or its ``velodyne/`` subfolder), streamed: the reader
of :mod:`bufferx_o3d.pipelines.sequence`. No ground truth.

The files are read in natural order (``full2`` before ``full10``). When most file names are times
(:func:`.sequence.stamp_from_name`: ``1689012345.123456.pcd``, nanoseconds ``1689012345123456789.bin``) the scans
get those timestamps and are read in time order; a file whose name is no time, or the same time as the one before,
is then skipped with a warning naming it."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..sequence import iter_timed_scan_files, list_scan_files, natural_key, stamp_from_name
from .base import Recording, RecordingError


class ScanFolder(Recording):
    """The scan files of a folder, read one at a time; an unreadable file is skipped with a warning naming it.
    :attr:`times` holds the files' timestamps when their names are times, else ``None``."""

    format = "folder"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        try:
            self.files = list_scan_files(self.path)
        except ValueError as exc:  # no scan files: one line, as every reader says it
            raise RecordingError(str(exc)) from None
        self.files, self.times = self._order_by_stamps(self.files)

    @staticmethod
    def _order_by_stamps(files: list[Path]) -> tuple[list[Path], Optional[list[float]]]:
        """``(files, their times)`` in time order when most names are times, else ``(files, None)``; files with no
        time or a repeated one are left out with a warning each."""
        stamps = [stamp_from_name(p) for p in files]
        timed = sum(t is not None for t in stamps)
        if 2 * timed <= len(files):
            return files, None
        kept: list[tuple[float, Path]] = []
        for t, p in sorted(
            ((t, p) for t, p in zip(stamps, files) if t is not None), key=lambda x: (x[0], natural_key(x[1]))
        ):
            if kept and t <= kept[-1][0]:
                warnings.warn(
                    f"skipping scan {p}: its name gives the time {t:.6f} s of {kept[-1][1].name} again", UserWarning
                )
                continue
            kept.append((t, p))
        for t, p in zip(stamps, files):
            if t is None:
                warnings.warn(
                    f"skipping scan {p}: its name is no timestamp, unlike {timed} of the folder's {len(files)} files",
                    UserWarning,
                )
        return [p for _, p in kept], [t for t, _ in kept]

    @classmethod
    def detect(cls, path: Path) -> bool:
        return path.is_dir()

    def __len__(self) -> int:
        return len(self.files)

    def timestamp(self, index: int) -> Optional[float]:
        """The time of scan ``index`` (seconds) from its file name, ``None`` when the names are no times."""
        return None if self.times is None else self.times[index]

    def _read(
        self, indices: range
    ) -> Iterator[tuple[int, str, Optional[float], Optional[np.ndarray], Optional[np.ndarray]]]:
        """Each scan with its per-point times where its file has them (``.pcd`` / ``.ply`` with a time field, as
        KISS-ICP's generic reader deskews with)."""
        files = [self.files[k] for k in indices]
        for k, (path, scan, times) in zip(indices, iter_timed_scan_files(files)):
            yield k, path.name, self.timestamp(k), scan, times

    def describe(self) -> str:
        return f"folder of scans {self.files[0].parent}, {len(self)} scans"
