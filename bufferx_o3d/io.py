"""File formats and input validation: point clouds, numpy <-> Open3D, and the text and binary formats of the
benchmark layouts (the project's one home for reading and writing files).

Everything entering the pipeline goes through :func:`as_points`, which returns a clean ``(N, 3)``
float64 array or raises a ``ValueError`` that names what is wrong with the input.

Layout formats:
- ``gt.log`` (Redwood/3DMatch trajectory): per pair a line ``i j n`` then four rows of a 4x4 matrix.
- ``gt.info``: per pair a line ``i j n`` then six rows of a 6x6 information matrix.
- KITTI-style poses (``poses/XX.txt``, ``poses_kitti.txt``, ``poses.txt``): one pose per line, 12 numbers (3x4
  row-major) or 16 (4x4).
- KITTI ``calib.txt``: lines ``KEY: 12 numbers``; ``Tr`` maps Velodyne points into the camera-0 frame.
- ``.bin`` scans as float32 records of ``columns`` values, x y z first (KITTI: 4, WOD converted to KITTI: 3).
"""

from __future__ import annotations

import ctypes
import io
import logging
import os
import re
import sys
import tempfile
import threading
import warnings
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from pathlib import Path
from typing import Any, Iterator, Mapping, Optional, Union

import numpy as np
import open3d as o3d

from .validation import check_values

PathLike = Union[str, os.PathLike]
SUPPORTED_SUFFIXES = (".ply", ".pcd", ".xyz", ".xyzn", ".xyzrgb", ".pts", ".bin", ".npy", ".txt")


def as_points(cloud: Any, name: str = "cloud", min_points: int = 1) -> np.ndarray:
    """Return ``cloud`` as a finite ``(N, 3)`` float64 array.

    Accepts ``o3d.geometry.PointCloud``, ``o3d.t.geometry.PointCloud``, numpy arrays of shape
    ``(N, 3)`` or ``(N, >3)`` (extra columns such as intensity are dropped), torch tensors, and
    nested sequences. Raises ``ValueError`` for empty input, wrong shapes, non-numeric dtypes and
    NaN / inf coordinates; ``TypeError`` for objects that are not point clouds at all.
    """
    if isinstance(cloud, o3d.geometry.PointCloud):
        arr = np.asarray(cloud.points)
    elif isinstance(cloud, o3d.t.geometry.PointCloud):
        if "positions" not in cloud.point:
            raise ValueError(f"{name}: the tensor point cloud has no positions")
        arr = cloud.point.positions.cpu().numpy()
    elif hasattr(cloud, "detach") and hasattr(cloud, "cpu"):  # torch tensor
        arr = cloud.detach().cpu().numpy()
    elif isinstance(cloud, (np.ndarray, list, tuple)):
        arr = np.asarray(cloud)
    else:
        raise TypeError(f"{name}: expected an Open3D PointCloud or an (N, 3) array, got {type(cloud).__name__}")
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise ValueError(f"{name}: coordinates must be numeric, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise ValueError(f"{name}: coordinates must be real numbers, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected an (N, 3) array, got shape {arr.shape}")
    if arr.shape[1] < 3:
        if arr.shape[0] == 3 and arr.shape[1] >= 1 and arr.shape[1] != 3:
            raise ValueError(f"{name}: got shape {arr.shape}; points must be rows (N, 3) - transpose a (3, N) array")
        raise ValueError(f"{name}: expected an (N, 3) array, got shape {arr.shape}")
    if arr.shape[1] > 3 and arr.shape[0] == 3 and arr.shape[1] > 4:
        raise ValueError(f"{name}: got shape {arr.shape}, which looks like a (3, N) array; pass points as rows (N, 3)")
    pts = np.ascontiguousarray(arr[:, :3], dtype=np.float64)
    check_values(pts, name, min_points)
    return pts


def to_open3d(points: np.ndarray) -> o3d.geometry.PointCloud:
    """An ``o3d.geometry.PointCloud`` holding ``points`` (``(N, 3)``; read-only arrays too, e.g. memory maps or
    Ray object-store arrays, which Open3D's ``Vector3dVector`` refuses: they are copied)."""
    pcd = o3d.geometry.PointCloud()
    arr = np.require(np.asarray(points, dtype=np.float64).reshape(-1, 3), requirements=["C", "W"])
    pcd.points = o3d.utility.Vector3dVector(arr)
    return pcd


def read_point_cloud(path: PathLike, drop_invalid: bool = True) -> np.ndarray:
    """Read a point cloud file into an ``(N, 3)`` float64 array.

    Formats by suffix: ``.ply .pcd .xyz .xyzn .xyzrgb .pts`` (Open3D), ``.bin`` (KITTI float32 x, y, z,
    intensity), ``.npy`` (``(N, 3+)`` array), ``.txt`` (whitespace-separated columns, x y z first).
    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for an unreadable, truncated or
    empty one. Points with NaN / inf coordinates are dropped when ``drop_invalid`` (real sensor
    files often contain them), otherwise they raise.
    """
    p = Path(path)
    arr = _read_rows(p)
    if drop_invalid and np.issubdtype(arr.dtype, np.number):
        arr = arr[np.isfinite(arr[:, :3]).all(axis=1)]
    return as_points(arr, name=str(p))


POINT_TIME_FIELDS = (
    ("t",),
    ("time",),
    ("timestamp",),
    ("timestamps",),
    ("offset_time",),
    ("stamps",),
    ("time_sec", "time_nsec"),
)
"""per-point time fields of LiDAR scans, in the order looked for: Ouster ``t`` (ns in the sweep), Velodyne ``time``
(s), Livox and Hesai ``timestamp``, Livox ``offset_time``, ``time_sec`` + ``time_nsec`` (Luminar and others), and the
other names KISS-ICP's generic reader knows (``timestamps``, ``stamps``); any unit"""


def point_time_field(names: Any) -> tuple[str, ...]:
    """The first of :data:`POINT_TIME_FIELDS` whose names are all among ``names`` (``()`` when none is)."""
    present = set(names)
    return next((field for field in POINT_TIME_FIELDS if all(n in present for n in field)), ())


def read_timed_point_cloud(path: PathLike) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """``(points, times)``: :func:`read_point_cloud`'s points and, for a ``.pcd`` or ``.ply`` scan whose header
    declares one of :data:`POINT_TIME_FIELDS`, each point's time within the sweep (float64, the field's own unit;
    ``time_sec`` + ``time_nsec`` in seconds), as KISS-ICP's generic reader deskews with. ``times`` is ``None``
    for other files, or with a :class:`UserWarning` where the field cannot be used (other length, not finite)."""
    p = Path(path)
    field = point_time_field(_header_fields(p)) if p.suffix.lower() in (".pcd", ".ply") and p.is_file() else ()
    if not field:
        return read_point_cloud(p), None
    if p.suffix.lower() == ".ply":
        _check_ply_header(p)
    else:
        _check_pcd_ascii(p)
    with native_output_captured() as said:
        attributes = o3d.t.io.read_point_cloud(str(p)).point
    failed = any(re.search(r"fail|error", line, re.IGNORECASE) for line in said)
    arr = attributes["positions"].numpy().astype(np.float64) if "positions" in attributes else np.empty((0, 3))
    if arr.size == 0 or failed:
        why = f"; the reader said: {' / '.join(said)}" if said else ""
        raise ValueError(f"{p}: no points could be read (corrupt, truncated or empty file){why}")
    keep = np.isfinite(arr).all(axis=1)
    points = as_points(arr[keep], name=str(p))
    try:
        times = attributes[field[0]].numpy().ravel().astype(np.float64)
        if len(field) == 2:  # seconds and nanoseconds
            times = times + 1e-9 * attributes[field[1]].numpy().ravel().astype(np.float64)
    except (KeyError, RuntimeError) as exc:
        warnings.warn(f"{p}: per-point times {'+'.join(field)} not read ({exc}); the scan is not deskewed")
        return points, None
    if len(times) != len(arr) or not np.isfinite(times[keep]).all():
        warnings.warn(
            f"{p}: per-point times {'+'.join(field)} unusable ({len(times)} values for {len(arr)} points, or not "
            "finite); the scan is not deskewed"
        )
        return points, None
    return points, times[keep]


def _header_fields(p: Path) -> list[str]:
    """The per-point fields a PCD header (``FIELDS``) or a PLY header (the ``vertex`` element's properties)
    declares; ``[]`` when the header cannot be read."""
    try:
        with open(p, "rb") as f:
            head = f.read(65536).decode("latin-1")
    except OSError:
        return []
    names: list[str] = []
    if p.suffix.lower() == ".pcd":
        for line in head.splitlines():
            words = line.split()
            if words and words[0].upper() == "FIELDS":
                return words[1:]
            if words and words[0].upper() == "DATA":
                break
        return []
    vertex = False
    for line in head.splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "element":
            vertex = len(words) > 1 and words[1] == "vertex"
        elif words[0] == "property" and vertex and len(words) >= 3 and words[1] != "list":
            names.append(words[2])
        elif words[0] == "end_header":
            break
    return names


def _read_rows(p: Path) -> np.ndarray:
    """The file's rows of numbers, x y z first, before invalid points are dropped (:func:`read_point_cloud`)."""
    if not p.exists():
        raise FileNotFoundError(f"point cloud file not found: {p}")
    if not p.is_file():
        raise ValueError(f"not a file: {p}")
    suffix = p.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise ValueError(f"{p}: unsupported suffix {suffix!r}; supported: {', '.join(SUPPORTED_SUFFIXES)}")
    if p.stat().st_size == 0:
        raise ValueError(f"{p}: the file is empty (0 bytes)")
    if suffix == ".bin":
        size = p.stat().st_size
        if size % 16 != 0:
            raise ValueError(
                f"{p}: {size} bytes is not a whole number of KITTI records (4 float32 = 16 bytes); "
                "the file is truncated or not a KITTI .bin"
            )
        arr = np.fromfile(p, dtype="<f4").reshape(-1, 4)[:, :3]
    elif suffix == ".npy":
        try:
            arr = np.load(p, allow_pickle=False)
        except Exception as exc:  # numpy raises several types for corrupt files
            raise ValueError(f"{p}: not a readable .npy array ({exc})") from None
    elif suffix == ".txt":
        try:
            with warnings.catch_warnings():  # numpy warns on a table without rows; the error below names it
                warnings.filterwarnings("ignore", "loadtxt: input contained no data", UserWarning)
                arr = np.loadtxt(p, ndmin=2)
        except Exception as exc:
            raise ValueError(f"{p}: not a whitespace-separated numeric table ({exc})") from None
        if arr.size == 0:
            raise ValueError(f"{p}: no rows of numbers (only blank lines or # comments)")
    else:
        arr = _read_open3d(p)
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{p}: expected rows of x y z, got an array of shape {arr.shape}")
    return arr


def _read_open3d(p: Path) -> np.ndarray:
    if p.suffix.lower() == ".ply":
        _check_ply_header(p)
    elif p.suffix.lower() == ".pcd":
        _check_pcd_ascii(p)
    with native_output_captured() as said:
        pcd = o3d.io.read_point_cloud(str(p), remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(pcd.points)
    failed = any(re.search(r"fail|error", line, re.IGNORECASE) for line in said)
    if pts.size == 0 or failed:  # Open3D returns the points it had allocated when a body fails half-way
        why = f"; the reader said: {' / '.join(said)}" if said else ""
        raise ValueError(f"{p}: no points could be read (corrupt, truncated or empty file){why}")
    for line in said:
        LOGGER.warning("%s: %s", p, line)
    return pts


LOGGER = logging.getLogger("bufferx_o3d")
"""reader messages that are not failures (Open3D's warnings on a file that was read) go here, at WARNING"""
_NATIVE_LOCK = threading.Lock()
_READER_LINE = re.compile(r"^(?:\x1b\[[0-9;]*m)*\[Open3D [A-Z]+\] |^RPly: ")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@contextmanager
def native_output_captured() -> Iterator[list[str]]:
    """Collect what Open3D's readers print while the block runs, instead of letting it reach the terminal.

    Open3D's logger writes its warnings to stdout from C++ and RPly (its PLY parser) to stderr through C stdio;
    neither goes through Python's ``sys.stdout`` / ``sys.stderr``, and Open3D's verbosity level does not reach RPly.
    So the process's file descriptors 1 and 2 point at temporary files for the block (one block at a time), Open3D
    is set to print warnings, and the lines of the two libraries are put in the yielded list (without colour codes
    and prefixes); anything else printed meanwhile (another thread) is written back where it was going.
    """
    said: list[str] = []
    py_out, py_err = io.StringIO(), io.StringIO()  # Open3D's Python module prints its log through sys.stdout
    with _NATIVE_LOCK, tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        streams = (sys.stdout, sys.stderr)
        for stream in streams:
            stream.flush()
        saved = (os.dup(1), os.dup(2))
        try:
            os.dup2(out.fileno(), 1)
            os.dup2(err.fileno(), 2)
            with (
                redirect_stdout(py_out),
                redirect_stderr(py_err),
                o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Warning),
            ):
                yield said
        finally:
            _flush_c_stdio()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
            for tmp, captured, stream in ((out, py_out, streams[0]), (err, py_err, streams[1])):
                tmp.seek(0)
                text = tmp.read().decode("utf-8", errors="replace") + captured.getvalue()
                other = []
                for line in text.splitlines():
                    if _READER_LINE.match(line):
                        said.append(_READER_LINE.sub("", _ANSI.sub("", line)).strip())
                    elif line.strip():
                        other.append(line + "\n")
                if other:
                    stream.write("".join(other))


def _flush_c_stdio() -> None:
    """fflush(NULL): C stdio's buffers (RPly's stderr, Open3D's stdout) into the captured files before they close."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to load (e.g. Windows without a CRT handle)
        pass


def _check_ply_header(p: Path) -> None:
    """Reject PLY files whose body is shorter than the header promises (Open3D reads them silently)."""
    with open(p, "rb") as fh:
        head = fh.read(65536)
    if not head.startswith(b"ply"):
        raise ValueError(f"{p}: not a PLY file (missing 'ply' magic)")
    end = head.find(b"end_header")
    if end < 0:
        raise ValueError(f"{p}: PLY header is incomplete (no end_header)")
    nl = head.find(b"\n", end)
    body_start = nl + 1 if nl >= 0 else len(head)
    lines = head[:end].decode("ascii", errors="replace").splitlines()
    fmt = next((ln.split()[1] for ln in lines if ln.startswith("format") and len(ln.split()) > 1), "")
    if not fmt.startswith("binary"):
        return
    elements: list[list[int]] = []  # [count, bytes per row]; -1 bytes marks variable-size rows
    for ln in lines:
        parts = ln.split()
        if len(parts) >= 3 and parts[0] == "element":
            elements.append([int(parts[2]), 0])
        elif len(parts) >= 3 and parts[0] == "property" and elements:
            if parts[1] == "list":
                elements[-1][1] = -1
            elif elements[-1][1] >= 0:
                elements[-1][1] += _PLY_SIZES.get(parts[1], 0)
    if any(row < 0 for _, row in elements):
        return  # faces with lists: size not known without parsing
    expected = sum(count * row for count, row in elements)
    actual = p.stat().st_size - body_start
    if actual < expected:
        raise ValueError(f"{p}: truncated PLY: the header promises {expected} bytes of data, the file has {actual}")


def _check_pcd_ascii(p: Path) -> None:
    """Reject ASCII PCD files with missing values or rows (Open3D fills them with uninitialised memory, silently)."""
    with open(p, "rb") as fh:
        data = fh.read()
    header: dict[str, list[str]] = {}
    pos = 0
    while pos < len(data):
        nl = data.find(b"\n", pos)
        line = data[pos : nl if nl >= 0 else len(data)].decode("ascii", errors="replace").split()
        pos = nl + 1 if nl >= 0 else len(data)
        if line and not line[0].startswith("#"):
            header[line[0].upper()] = line[1:]
            if line[0].upper() == "DATA":
                break
    if header.get("DATA", [""])[:1] != ["ascii"]:
        return  # binary bodies: Open3D itself reports short reads
    try:
        values = sum(int(c) for c in header.get("COUNT", ["1"] * len(header.get("FIELDS", []))))
        points = int(header["POINTS"][0])
    except (KeyError, IndexError, ValueError):
        return  # a header Open3D will refuse itself
    rows = [r for r in data[pos:].split(b"\n") if r.strip()]
    if len(rows) < points:
        raise ValueError(f"{p}: truncated PCD: the header promises {points} points, the file has {len(rows)} rows")
    for k, row in enumerate(rows[:points]):
        if len(row.split()) != values:
            raise ValueError(
                f"{p}: PCD data row {k + 1} has {len(row.split())} values, the header declares {values} per point"
            )


_PLY_SIZES = {
    "char": 1,
    "uchar": 1,
    "int8": 1,
    "uint8": 1,
    "short": 2,
    "ushort": 2,
    "int16": 2,
    "uint16": 2,
    "int": 4,
    "uint": 4,
    "int32": 4,
    "uint32": 4,
    "float": 4,
    "float32": 4,
    "double": 8,
    "float64": 8,
}


def write_point_cloud(
    path: PathLike, points: Any, float32: bool = False, fields: Optional[Mapping[str, np.ndarray]] = None
) -> Path:
    """Write ``points`` to ``path``; the format follows the suffix (as in :func:`read_point_cloud`).

    ``float32``: store binary float32 coordinates in a ``.ply`` / ``.pcd`` (as 3DMatch ships its fragments) instead
    of Open3D's float64 (``.bin`` is always float32 x y z intensity, KITTI's records, with intensity 0).
    ``fields``: more per-point values of a binary ``.pcd`` / ``.ply`` by name (e.g. ``{"t": ns}``, the per-point
    times :func:`read_timed_point_cloud` reads), one per point; float32 coordinates then.
    """
    pts = as_points(points)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    suffix = p.suffix.lower()
    if fields:
        if suffix not in (".pcd", ".ply"):
            raise ValueError(f"{p}: per-point fields go into a .pcd or .ply file, not {suffix!r}")
        pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts.astype(np.float32)))
        for name, values in fields.items():
            values = np.ascontiguousarray(values).reshape(-1, 1)
            if len(values) != len(pts):
                raise ValueError(f"{p}: field {name!r} has {len(values)} values for {len(pts)} points")
            if suffix == ".ply" and values.dtype == np.uint32:  # Open3D writes no uint32 PLY property
                values = values.astype(np.float64 if values.max(initial=0) >= 2**31 else np.int32)
            pcd.point[name] = o3d.core.Tensor(values)
        if not o3d.t.io.write_point_cloud(str(p), pcd, write_ascii=False, compressed=False):
            raise OSError(f"Open3D could not write {p}")
        return p
    if suffix == ".bin":
        rec = np.zeros((len(pts), 4), dtype="<f4")
        rec[:, :3] = pts
        rec.tofile(p)
    elif suffix == ".npy":
        np.save(p, pts)
    elif suffix == ".txt":
        np.savetxt(p, pts, fmt="%.6f")
    elif float32 and suffix in (".ply", ".pcd"):
        pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts.astype(np.float32)))
        if not o3d.t.io.write_point_cloud(str(p), pcd, write_ascii=False, compressed=False):
            raise OSError(f"Open3D could not write {p}")
    elif suffix in SUPPORTED_SUFFIXES:
        if not o3d.io.write_point_cloud(str(p), to_open3d(pts)):
            raise OSError(f"Open3D could not write {p}")
    else:
        raise ValueError(f"{p}: unsupported suffix {suffix!r}; supported: {', '.join(SUPPORTED_SUFFIXES)}")
    return p


# Trajectory logs, information matrices, pose lists, calibration and raw scans of the benchmark layouts.


def _numbers(line: str, path: Path, lineno: int) -> list[float]:
    try:
        return [float(x) for x in line.replace(",", " ").split()]
    except ValueError:
        raise ValueError(f"{path}:{lineno}: expected numbers, got {line.strip()!r}") from None


def _read_blocks(path: PathLike, rows: int, cols: int, what: str) -> dict[tuple[int, int], np.ndarray]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{what} not found: {p}")
    lines = [(k + 1, ln) for k, ln in enumerate(p.read_text().splitlines()) if ln.strip()]
    if len(lines) % (rows + 1) != 0:
        raise ValueError(
            f"{p}: {len(lines)} non-empty lines is not a whole number of {what} records "
            f"(a header 'i j n' and {rows} rows each)"
        )
    out: dict[tuple[int, int], np.ndarray] = {}
    for start in range(0, len(lines), rows + 1):
        lineno, header = lines[start]
        head = _numbers(header, p, lineno)
        if len(head) < 2 or any(h != int(h) for h in head[:2]):
            raise ValueError(f"{p}:{lineno}: expected a header 'i j n', got {header.strip()!r}")
        block = []
        for ln_no, ln in lines[start + 1 : start + 1 + rows]:
            row = _numbers(ln, p, ln_no)
            if len(row) != cols:
                raise ValueError(f"{p}:{ln_no}: expected {cols} numbers, got {len(row)}")
            block.append(row)
        mat = np.array(block, dtype=np.float64)
        if not np.isfinite(mat).all():
            raise ValueError(f"{p}:{lineno}: the {what} of pair {head[0]:g} {head[1]:g} has NaN or inf")
        out[(int(head[0]), int(head[1]))] = mat
    return out


def read_log(path: PathLike) -> dict[tuple[int, int], np.ndarray]:
    """``{(i, j): 4x4 matrix}`` from a ``gt.log`` file, in file order."""
    return _read_blocks(path, 4, 4, "trajectory log")


def read_info(path: PathLike) -> dict[tuple[int, int], np.ndarray]:
    """``{(i, j): 6x6 information matrix}`` from a ``gt.info`` file."""
    return _read_blocks(path, 6, 6, "information file")


def _write_blocks(path: PathLike, blocks: Mapping[tuple[int, int], Any], shape: tuple[int, int], n: int) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with open(p, "w") as fh:
        for (i, j), mat in blocks.items():
            m = np.asarray(mat, dtype=np.float64)
            if m.shape != shape:
                raise ValueError(f"pair {i} {j}: expected a {shape[0]}x{shape[1]} matrix, got shape {m.shape}")
            fh.write(f"{i}\t{j}\t{n}\n")
            for row in m:
                fh.write("\t".join(f"{v:.10e}" for v in row) + "\n")
    return p


def write_log(path: PathLike, transforms: Mapping[tuple[int, int], Any], num_fragments: int) -> Path:
    """Write ``{(i, j): 4x4}`` as a ``gt.log`` (e.g. results for the official 3DMatch evaluation)."""
    return _write_blocks(path, transforms, (4, 4), num_fragments)


def write_info(path: PathLike, infos: Mapping[tuple[int, int], Any], num_fragments: int) -> Path:
    """Write ``{(i, j): 6x6}`` as a ``gt.info``."""
    return _write_blocks(path, infos, (6, 6), num_fragments)


def read_poses(path: PathLike) -> np.ndarray:
    """``(N, 4, 4)`` poses from a file with one pose per line (12 numbers: 3x4 row-major, or 16: 4x4)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"poses file not found: {p}")
    poses = []
    for lineno, line in enumerate(p.read_text().splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        vals = _numbers(line, p, lineno)
        if len(vals) not in (12, 16):
            raise ValueError(f"{p}:{lineno}: a pose needs 12 numbers (3x4) or 16 (4x4), got {len(vals)}")
        T = np.eye(4)
        T[: len(vals) // 4] = np.array(vals).reshape(-1, 4)
        if not np.isfinite(T).all():
            raise ValueError(f"{p}:{lineno}: pose has NaN or inf")
        poses.append(T)
    if not poses:
        raise ValueError(f"{p}: no poses in the file")
    return np.stack(poses)


def write_poses(path: PathLike, poses: Any) -> Path:
    """Write ``(N, 4, 4)`` poses as KITTI lines (3x4 row-major)."""
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise ValueError(f"poses: expected an (N, 4, 4) array, got shape {P.shape}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(p, P[:, :3, :].reshape(len(P), 12), fmt="%.10e")
    return p


def read_kitti_calib(path: PathLike, key: str = "Tr") -> np.ndarray:
    """The 4x4 transform stored under ``key`` in a KITTI ``calib.txt`` (``Tr``: Velodyne -> camera 0)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"KITTI calibration not found: {p}")
    for lineno, line in enumerate(p.read_text().splitlines(), start=1):
        name, _, rest = line.partition(":")
        if name.strip() == key:
            vals = _numbers(rest, p, lineno)
            if len(vals) != 12:
                raise ValueError(f"{p}:{lineno}: {key} needs 12 numbers, got {len(vals)}")
            T = np.eye(4)
            T[:3] = np.array(vals).reshape(3, 4)
            return T
    raise ValueError(f"{p}: no '{key}:' line")


def read_bin_scan(path: PathLike, columns: int) -> np.ndarray:
    """x y z of a float32 ``.bin`` scan with ``columns`` values per point; NaN/inf points are dropped."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"scan not found: {p}")
    size = p.stat().st_size
    if size == 0 or size % (4 * columns) != 0:
        raise ValueError(
            f"{p}: {size} bytes is not a whole, non-zero number of {columns}-float32 records ({4 * columns} bytes each)"
        )
    pts = np.fromfile(p, dtype="<f4").reshape(-1, columns)[:, :3].astype(np.float64)
    return as_points(pts[np.isfinite(pts).all(axis=1)], name=str(p))
