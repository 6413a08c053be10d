"""Point cloud input and output: files, numpy <-> Open3D, and input validation.

Everything entering the pipeline goes through :func:`as_points`, which returns a clean ``(N, 3)``
float64 array or raises a ``ValueError`` that names what is wrong with the input.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Union

import numpy as np
import open3d as o3d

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
        raise TypeError(
            f"{name}: expected an Open3D PointCloud or an (N, 3) array, got {type(cloud).__name__}"
        )
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise ValueError(f"{name}: coordinates must be numeric, got dtype {arr.dtype}")
    if np.iscomplexobj(arr):
        raise ValueError(f"{name}: coordinates must be real numbers, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected an (N, 3) array, got shape {arr.shape}")
    if arr.shape[1] < 3:
        if arr.shape[0] == 3 and arr.shape[1] >= 1 and arr.shape[1] != 3:
            raise ValueError(
                f"{name}: got shape {arr.shape}; points must be rows (N, 3) - transpose a (3, N) array"
            )
        raise ValueError(f"{name}: expected an (N, 3) array, got shape {arr.shape}")
    if arr.shape[1] > 3 and arr.shape[0] == 3 and arr.shape[1] > 4:
        raise ValueError(
            f"{name}: got shape {arr.shape}, which looks like a (3, N) array; pass points as rows (N, 3)"
        )
    pts = np.ascontiguousarray(arr[:, :3], dtype=np.float64)
    if pts.shape[0] == 0:
        raise ValueError(f"{name} is empty (0 points)")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        bad = int((~finite).sum())
        raise ValueError(
            f"{name}: {bad} of {len(pts)} points have NaN or inf coordinates; remove them first "
            f"(e.g. pts[np.isfinite(pts).all(axis=1)])"
        )
    if pts.shape[0] < min_points:
        raise ValueError(f"{name} has {pts.shape[0]} points; at least {min_points} are needed")
    return pts


def to_open3d(points: np.ndarray) -> o3d.geometry.PointCloud:
    """An ``o3d.geometry.PointCloud`` holding ``points`` (``(N, 3)``)."""
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64).reshape(-1, 3))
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
            arr = np.loadtxt(p, ndmin=2)
        except Exception as exc:
            raise ValueError(f"{p}: not a whitespace-separated numeric table ({exc})") from None
    else:
        arr = _read_open3d(p)
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise ValueError(f"{p}: expected rows of x y z, got an array of shape {arr.shape}")
    if drop_invalid and np.issubdtype(arr.dtype, np.number):
        arr = arr[np.isfinite(arr[:, :3]).all(axis=1)]
    return as_points(arr, name=str(p))


def _read_open3d(p: Path) -> np.ndarray:
    if p.suffix.lower() == ".ply":
        _check_ply_header(p)
    pcd = o3d.io.read_point_cloud(str(p), remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(pcd.points)
    if pts.size == 0:
        raise ValueError(f"{p}: no points could be read (corrupt, truncated or empty file)")
    return pts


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
        raise ValueError(
            f"{p}: truncated PLY: the header promises {expected} bytes of data, the file has {actual}"
        )


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
              "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4,
              "double": 8, "float64": 8}


def write_point_cloud(path: PathLike, points: Any) -> Path:
    """Write ``points`` to ``path``; the format follows the suffix (as in :func:`read_point_cloud`)."""
    pts = as_points(points)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    suffix = p.suffix.lower()
    if suffix == ".bin":
        rec = np.zeros((len(pts), 4), dtype="<f4")
        rec[:, :3] = pts
        rec.tofile(p)
    elif suffix == ".npy":
        np.save(p, pts)
    elif suffix == ".txt":
        np.savetxt(p, pts, fmt="%.6f")
    elif suffix in SUPPORTED_SUFFIXES:
        if not o3d.io.write_point_cloud(str(p), to_open3d(pts)):
            raise OSError(f"Open3D could not write {p}")
    else:
        raise ValueError(f"{p}: unsupported suffix {suffix!r}; supported: {', '.join(SUPPORTED_SUFFIXES)}")
    return p
