"""Text and binary formats of the benchmark layouts: trajectory logs, information matrices, pose lists, scans.

- ``gt.log`` (Redwood/3DMatch trajectory): per pair a line ``i j n`` then four rows of a 4x4 matrix.
- ``gt.info``: per pair a line ``i j n`` then six rows of a 6x6 information matrix.
- KITTI-style poses (``poses/XX.txt``, ``poses_kitti.txt``, ``poses.txt``): one pose per line, 12 numbers (3x4
  row-major) or 16 (4x4).
- KITTI ``calib.txt``: lines ``KEY: 12 numbers``; ``Tr`` maps Velodyne points into the camera-0 frame.
- ``.bin`` scans as float32 records of ``columns`` values, x y z first (KITTI: 4, WOD converted to KITTI: 3).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bufferx_o3d.io import PathLike, as_points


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
            f"{p}: {size} bytes is not a whole, non-zero number of {columns}-float32 records "
            f"({4 * columns} bytes each)"
        )
    pts = np.fromfile(p, dtype="<f4").reshape(-1, columns)[:, :3].astype(np.float64)
    return as_points(pts[np.isfinite(pts).all(axis=1)], name=str(p))
