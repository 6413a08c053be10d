"""Recording readers behind one interface (:class:`~.base.Recording`), one file per format, and their registry.

=========  ==========================================================================================
``folder`` a folder of scan files in name order (:mod:`.folder`)
``kitti``  a KITTI odometry sequence: ``velodyne/*.bin``, ``times.txt``, ground-truth poses (:mod:`.kitti`)
``rosbag`` ROS 1 ``.bag`` / ROS 2 bag (sqlite3, mcap), ``sensor_msgs/PointCloud2`` (:mod:`.rosbag`, extra ``ros``)
=========  ==========================================================================================

:func:`open_recording` picks the reader from the path (``format="auto"``): a bag, then a KITTI sequence, then a
plain folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

from .base import MIN_POINTS, Frame, Recording, RecordingError, Selection
from .folder import ScanFolder
from .kitti import KittiSequence
from .rosbag import RosBag

READERS: dict[str, type[Recording]] = {"rosbag": RosBag, "kitti": KittiSequence, "folder": ScanFolder}
"""the readers by name, in the order ``auto`` tries them"""

FORMATS = ("auto", *READERS)


def open_recording(path: Union[str, Path], format: str = "auto", topic: Optional[str] = None) -> Recording:
    """Open a recording with the reader ``format`` (``auto``: the first whose ``detect`` accepts the path).

    ``topic`` chooses the point cloud topic of a bag (needed when it has several). Raises
    ``FileNotFoundError`` for a missing path and :class:`RecordingError` for one no reader can read.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"recording not found: {path}")
    if format == "auto":
        format = next((name for name, reader in READERS.items() if reader.detect(path)), "")
        if not format:
            raise RecordingError(
                f"{path}: not a recording (a folder of scans, a KITTI sequence, a ROS 1 .bag or a ROS 2 bag folder)"
            )
    elif format not in READERS:
        raise RecordingError(f"unknown format {format!r}; choose from {', '.join(FORMATS)}")
    elif not READERS[format].detect(path):
        raise RecordingError(f"{path}: not a {format} recording")
    if topic is not None and format != "rosbag":
        raise RecordingError(f"--topic {topic} is for ROS bags; {path} is a {format} recording")
    return RosBag(path, topic) if format == "rosbag" else READERS[format](path)


__all__ = [
    "FORMATS",
    "MIN_POINTS",
    "READERS",
    "Frame",
    "KittiSequence",
    "Recording",
    "RecordingError",
    "RosBag",
    "ScanFolder",
    "Selection",
    "open_recording",
]
