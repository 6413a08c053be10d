"""A KITTI odometry sequence: ``velodyne/<frame>.bin`` scans, with ``times.txt`` (seconds, one per scan) and ground
truth when the sequence has it: ``poses.txt`` beside ``velodyne/`` or KITTI's ``<root>/poses/<seq>.txt`` (camera-0
poses), turned into LiDAR poses by ``calib.txt``'s ``Tr`` as in :mod:`bufferx_o3d.datasets.kitti`. ``bufferx
simulate --sequence`` writes this layout."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from bufferx_o3d.io import read_kitti_calib, read_poses

from .base import RecordingError
from .folder import ScanFolder


class KittiSequence(ScanFolder):
    """A KITTI sequence folder (the one holding ``velodyne/``)."""

    format = "kitti"

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.times = self._read_times(self.path / "times.txt")  # the scans' times: times.txt's, not the file names
        poses = self._ground_truth_file()
        if poses is not None:
            P = read_poses(poses)
            if len(P) < len(self):
                raise RecordingError(f"{poses}: {len(P)} poses for {len(self)} scans")
            calib = self.path / "calib.txt"
            Tr = read_kitti_calib(calib) if calib.is_file() else np.eye(4)
            self.ground_truth = {k: P[k] @ Tr for k in range(len(self))}
            self.ground_truth_file: Optional[Path] = poses
        else:
            self.ground_truth_file = None

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "velodyne").is_dir() and any((path / "velodyne").glob("*.bin"))

    def _read_times(self, path: Path) -> Optional[np.ndarray]:
        if not path.is_file():
            return None
        try:
            times = np.loadtxt(path, ndmin=1, dtype=np.float64)
        except ValueError as exc:
            raise RecordingError(f"{path}: not one number per line ({exc})") from None
        if times.ndim != 1 or len(times) < len(self):
            raise RecordingError(f"{path}: {times.size} timestamps for {len(self)} scans")
        return times  # a time that does not increase: that scan is skipped with a warning (Recording.frames)

    def _ground_truth_file(self) -> Optional[Path]:
        for candidate in (self.path / "poses.txt", self.path.parent.parent / "poses" / f"{self.path.name}.txt"):
            if candidate.is_file():
                return candidate
        return None

    def timestamp(self, index: int) -> Optional[float]:
        return None if self.times is None else float(self.times[index])

    def describe(self) -> str:
        extras = [name for name, have in (("times", self.times is not None), ("poses", self.ground_truth)) if have]
        return f"KITTI sequence {self.path}, {len(self)} scans" + (f" ({', '.join(extras)})" if extras else "")
