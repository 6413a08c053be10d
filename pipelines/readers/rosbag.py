"""ROS 1 ``.bag`` files and ROS 2 bags (a folder with ``metadata.yaml``, storage sqlite3 or mcap) read with the
``rosbags`` package: pure Python, no ROS installation (``pip install 'bufferx-o3d[ros]'``).

The scans are the ``sensor_msgs/PointCloud2`` messages of one topic (``topic``, or the bag's only point cloud topic),
streamed in the order they were recorded; each is decoded from its ``x``, ``y``, ``z`` fields (any numeric type,
either byte order, padded points and rows), NaN and all-zero (no return) points dropped. The timestamp is the
message's ``header.stamp``, or the time it was recorded when the stamp is zero. :func:`write_rosbag` writes scans
as such a bag (tests, docs, simulated recordings).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Iterable, Iterator, Literal, Optional

import numpy as np

from bufferx_o3d.io import point_time_field
from bufferx_o3d.optional import require

from .base import Recording, RecordingError

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
_ROS_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
"""``sensor_msgs/PointField`` datatypes (INT8 ... FLOAT64) as numpy type codes"""


def _rosbags(module: str):
    return require(f"rosbags.{module}", "reading and writing ROS bags")


def is_rosbag(path: Path) -> bool:
    """A ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml``) or a ROS 2 storage file (``.db3``, ``.mcap``)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix.lower() in (".bag", ".db3", ".mcap")


def decode_pointcloud2(msg: Any) -> np.ndarray:
    """``(N, 3)`` float64 x, y, z of a ``sensor_msgs/PointCloud2`` message; NaN / inf and all-zero points dropped."""
    return decode_pointcloud2_timed(msg)[0]


def decode_pointcloud2_timed(msg: Any) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """``(points, times)``: :func:`decode_pointcloud2`'s points and each one's time from the first of
    :data:`bufferx_o3d.io.POINT_TIME_FIELDS` the message has (float64, the field's own unit; ``None`` without one)."""
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise ValueError(f"PointCloud2 without field(s) {', '.join(missing)} (fields: {', '.join(fields) or 'none'})")
    order = ">" if msg.is_bigendian else "<"
    timed = point_time_field(fields)
    decoded = [*"xyz", *timed]
    types = {}
    for n in decoded:
        code = _ROS_DTYPES.get(int(fields[n].datatype))
        if code is None:
            raise ValueError(f"PointCloud2 field {n!r} has unknown datatype {fields[n].datatype}")
        types[n] = np.dtype(order + code)
    step, width, height = int(msg.point_step), int(msg.width), int(msg.height)
    for n in decoded:
        if int(fields[n].offset) + types[n].itemsize > step:
            raise ValueError(f"PointCloud2 field {n!r} at offset {fields[n].offset} lies outside point_step {step}")
    dtype = np.dtype(
        {
            "names": decoded,
            "formats": [types[n] for n in decoded],
            "offsets": [int(fields[n].offset) for n in decoded],
            "itemsize": step,
        }
    )
    data = np.asarray(msg.data, dtype=np.uint8)
    row = int(msg.row_step) or width * step
    if width * height == 0:
        return np.empty((0, 3)), (np.empty(0) if timed else None)
    if row < width * step or len(data) < row * (height - 1) + width * step:
        raise ValueError(
            f"PointCloud2 data of {len(data)} bytes is too short for {height} x {width} points "
            f"(point_step {step}, row_step {row})"
        )
    rows = [np.frombuffer(data, dtype=dtype, count=width, offset=r * row) for r in range(height)]
    cloud = np.concatenate(rows) if height > 1 else rows[0]
    pts = np.stack([cloud[n].astype(np.float64) for n in "xyz"], axis=1)
    keep = np.isfinite(pts).all(axis=1) & (pts != 0).any(axis=1)
    if not timed:
        return pts[keep], None
    times = cloud[timed[0]].astype(np.float64)
    if len(timed) == 2:  # seconds and nanoseconds
        times = times + 1e-9 * cloud[timed[1]].astype(np.float64)
    return pts[keep], times[keep]


def encode_pointcloud2(points: np.ndarray, stamp: float, frame_id: str, typestore: Any, seq: int = 0) -> Any:
    """A ``sensor_msgs/PointCloud2`` of ``typestore`` (ROS 1 or 2) with float32 ``x y z intensity`` (intensity 0),
    one row, little-endian, stamped ``stamp`` seconds."""
    types = typestore.types
    Field, Header, Time = (
        types["sensor_msgs/msg/PointField"],
        types["std_msgs/msg/Header"],
        types["builtin_interfaces/msg/Time"],
    )
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    cloud = np.zeros((len(pts), 4), dtype="<f4")
    cloud[:, :3] = pts
    sec = int(np.floor(stamp))
    time = Time(sec=sec, nanosec=int(round((stamp - sec) * 1e9)) % 1_000_000_000)
    header_fields = {"stamp": time, "frame_id": frame_id}
    if "seq" in Header.__dataclass_fields__:  # ROS 1 headers count their messages
        header_fields["seq"] = seq
    fields = [Field(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate(("x", "y", "z", "intensity"))]
    return types[POINTCLOUD2](
        header=Header(**header_fields),
        height=1,
        width=len(pts),
        fields=fields,
        is_bigendian=False,
        point_step=16,
        row_step=16 * len(pts),
        data=np.frombuffer(cloud.tobytes(), dtype=np.uint8),
        is_dense=True,
    )


def typestore_for(ros_version: int) -> Any:
    """rosbags' message definitions for ROS 1 (Noetic) or ROS 2 (Humble)."""
    typesys = _rosbags("typesys")
    return typesys.get_typestore(typesys.Stores.ROS1_NOETIC if ros_version == 1 else typesys.Stores.ROS2_HUMBLE)


def write_rosbag(
    path: Path,
    scans: Iterable[np.ndarray],
    timestamps: Iterable[float],
    topic: str = "/points",
    frame_id: str = "lidar",
    ros_version: Literal[1, 2] = 2,
    storage: Literal["sqlite3", "mcap"] = "sqlite3",
) -> Path:
    """Write scans (sensor frames) as ``sensor_msgs/PointCloud2`` messages on ``topic``: a ROS 1 ``.bag`` file or a
    ROS 2 bag folder with ``storage``; each message stamped and recorded at its timestamp (seconds)."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists; a bag is written only to a new path")
    typestore = typestore_for(ros_version)
    if ros_version == 1:
        writer = _rosbags("rosbag1").Writer(path)
    else:
        rosbag2 = _rosbags("rosbag2")
        plugin = {"sqlite3": rosbag2.StoragePlugin.SQLITE3, "mcap": rosbag2.StoragePlugin.MCAP}[storage]
        writer = rosbag2.Writer(path, version=rosbag2.Writer.VERSION_LATEST, storage_plugin=plugin)
    with writer:
        connection = writer.add_connection(topic, POINTCLOUD2, typestore=typestore)
        for k, (scan, stamp) in enumerate(zip(scans, timestamps)):
            msg = encode_pointcloud2(scan, float(stamp), frame_id, typestore, seq=k)
            data = (
                typestore.serialize_ros1(msg, POINTCLOUD2)
                if ros_version == 1
                else typestore.serialize_cdr(msg, POINTCLOUD2)
            )
            writer.write(connection, int(round(float(stamp) * 1e9)), data)
    return path


class RosBag(Recording):
    """The point clouds of one topic of a ROS 1 or ROS 2 bag."""

    format = "rosbag"
    stamps_in_messages = True

    def __init__(self, path: Path, topic: Optional[str] = None) -> None:
        super().__init__(path)
        highlevel = _rosbags("highlevel")
        typesys = _rosbags("typesys")
        # bags without embedded message definitions (early ROS 2) are read with the latest standard ones
        self._typestore = typesys.get_typestore(typesys.Stores.LATEST)
        try:
            with self._open() as reader:
                topics = {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}
                self.ros_version = 2 if reader.is2 else 1
        except (highlevel.AnyReaderError, OSError, ValueError) as exc:
            raise RecordingError(f"{self.path}: not a readable ROS bag ({exc})") from None
        clouds = {name: n for name, (kind, n) in topics.items() if kind == POINTCLOUD2}
        listing = ", ".join(f"{name} ({kind}, {n} messages)" for name, (kind, n) in sorted(topics.items()))
        if topic is not None:
            if topic not in topics:
                raise RecordingError(f"{self.path}: no topic {topic}; the bag has: {listing or 'no topics'}")
            if topic not in clouds:
                raise RecordingError(f"{self.path}: topic {topic} is {topics[topic][0]}, not {POINTCLOUD2}")
        elif not clouds:
            raise RecordingError(f"{self.path}: no {POINTCLOUD2} topic; the bag has: {listing or 'no topics'}")
        elif len(clouds) > 1:
            names = ", ".join(f"{name} ({n} messages)" for name, n in sorted(clouds.items()))
            raise RecordingError(f"{self.path}: several point cloud topics ({names}); choose one with --topic")
        else:
            topic = next(iter(clouds))
        self.topic = topic
        self._count = clouds[topic]
        if self._count == 0:
            raise RecordingError(f"{self.path}: topic {topic} has no messages")

    @classmethod
    def detect(cls, path: Path) -> bool:
        return is_rosbag(path)

    def _open(self):
        return _rosbags("highlevel").AnyReader([self.path], default_typestore=self._typestore)

    def __len__(self) -> int:
        return self._count

    def _read(self, indices: range) -> Iterator[tuple]:
        if not len(indices):
            return
        highlevel = _rosbags("highlevel")
        wanted, last = set(indices), indices[-1]
        with self._open() as reader:
            connections = [c for c in reader.connections if c.topic == self.topic]
            for k, (connection, recorded, raw) in enumerate(reader.messages(connections=connections)):
                if k > last:
                    break
                if k not in wanted:
                    continue
                name = f"{self.topic} message {k}"
                try:
                    msg = reader.deserialize(raw, connection.msgtype)
                    stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                    points, times = decode_pointcloud2_timed(msg)
                except (highlevel.AnyReaderError, ValueError, AttributeError) as exc:
                    warnings.warn(f"skipping unreadable scan {name}: {exc}", UserWarning, stacklevel=2)
                    yield k, name, None, None
                    continue
                yield k, name, float(stamp) if stamp > 0 else 1e-9 * recorded, points, times

    def describe(self) -> str:
        return f"ROS {self.ros_version} bag {self.path}, topic {self.topic}, {len(self)} scans"
