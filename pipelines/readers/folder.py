"""A folder of scan files in name order (``.ply .pcd .xyz .bin .npy ...``, or its ``velodyne/`` subfolder): the
reader of :mod:`bufferx_o3d.pipelines.sequence`, streamed. No timestamps; no ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from ..sequence import iter_scan_files, list_scan_files
from .base import Recording, RecordingError


class ScanFolder(Recording):
    """The scan files of a folder, read one at a time; an unreadable file is skipped with a warning naming it."""

    format = "folder"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        try:
            self.files = list_scan_files(self.path)
        except ValueError as exc:  # no scan files: one line, as every reader says it
            raise RecordingError(str(exc)) from None

    @classmethod
    def detect(cls, path: Path) -> bool:
        return path.is_dir()

    def __len__(self) -> int:
        return len(self.files)

    def timestamp(self, index: int) -> Optional[float]:
        """The time of scan ``index`` (seconds), ``None``: a plain folder has none."""
        return None

    def _read(self, indices: range) -> Iterator[tuple[int, str, Optional[float], Optional[np.ndarray]]]:
        files = [self.files[k] for k in indices]
        for k, (path, scan) in zip(indices, iter_scan_files(files)):
            yield k, path.name, self.timestamp(k), scan

    def describe(self) -> str:
        return f"folder of scans {self.files[0].parent}, {len(self)} scans"
