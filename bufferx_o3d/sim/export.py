"""Writing simulated data in layouts real tools read: 3DMatch (``cloud_bin_*.ply`` + ``gt.log``), KITTI
odometry (``velodyne/*.bin`` + ``poses.txt``), and a JSON manifest per dataset."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d

from .pairs import ScanPair, ScanSequence
from .presets import get_preset

MANIFEST = "manifest.json"


def write_ply(path: Path, points: np.ndarray) -> Path:
    """Binary little-endian PLY with float32 x, y, z (as 3DMatch ships its fragments)."""
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.asarray(points, dtype=np.float32).reshape(-1, 3)))
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.t.io.write_point_cloud(str(path), pcd, write_ascii=False, compressed=False):
        raise OSError(f"Open3D could not write {path}")
    return path


def _matrix_lines(T: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.10f}" for v in row) + "\n" for row in np.asarray(T, dtype=np.float64))


def _cloud_key(pair: ScanPair, role: str) -> tuple:
    m = pair.meta
    frame = m.get(f"{role}_fragment", m.get(f"{role}_frame"))
    return int(frame), str(m.get(f"{role}_sensor", ""))


def export_3dmatch(pairs: list[ScanPair], out_dir: str | Path, seed: int | None = None) -> Path:
    """One folder per scene (``scene_000``...) with ``cloud_bin_<k>.ply`` and ``gt.log``, plus the manifest.

    ``gt.log`` holds, per pair, the line ``i j n`` (target id, source id, clouds in the folder) and the
    4x4 matrix mapping cloud ``j`` into the frame of cloud ``i`` (3DMatch's convention).
    """
    if not pairs:
        raise ValueError("no pairs to export")
    out = Path(out_dir)
    scenes: dict[int, list[ScanPair]] = {}
    for p in pairs:
        scenes.setdefault(int(p.meta.get("scene_index", 0)), []).append(p)
    records: list[dict[str, Any]] = []
    for index, group in scenes.items():
        folder = out / f"scene_{index:03d}"
        clouds: dict[tuple, np.ndarray] = {}
        for p in group:
            clouds.setdefault(_cloud_key(p, "target"), p.target)
            clouds.setdefault(_cloud_key(p, "source"), p.source)
        ids = {key: k for k, key in enumerate(sorted(clouds))}
        for key, k in ids.items():
            write_ply(folder / f"cloud_bin_{k}.ply", clouds[key])
        with open(folder / "gt.log", "w") as fh:
            for p in group:
                i, j = ids[_cloud_key(p, "target")], ids[_cloud_key(p, "source")]
                fh.write(f"{i} {j} {len(ids)}\n")
                fh.write(_matrix_lines(p.T_gt))
                records.append({"scene": folder.name, "target": f"{folder.name}/cloud_bin_{i}.ply",
                                "source": f"{folder.name}/cloud_bin_{j}.ply", "T_gt": np.asarray(p.T_gt).tolist(),
                                "overlap": p.overlap, "criteria": p.criteria,
                                **{k: v for k, v in p.meta.items() if k in ("source_sensor", "target_sensor",
                                                                          "distance_m")}})
        (folder / "scene.json").write_text(json.dumps(group[0].meta.get("scene", {}), indent=1))
    preset = str(pairs[0].meta.get("preset", ""))
    write_manifest(out, preset, seed if seed is not None else pairs[0].meta.get("seed"), "3dmatch",
                   {"pairs": records})
    return out


def export_kitti(sequence: ScanSequence, out_dir: str | Path, rate_hz: float = 10.0) -> Path:
    """KITTI odometry layout: ``velodyne/000000.bin`` (float32 x y z intensity, intensity 0), ``poses.txt``
    (row-major 3x4 pose of each scan in the frame of scan 0: p_0 = P_k p_k), ``times.txt``, ``calib.txt``
    (identity ``Tr``: poses are given in the LiDAR frame), and the manifest."""
    if not sequence.scans:
        raise ValueError("the sequence has no scans")
    out = Path(out_dir)
    (out / "velodyne").mkdir(parents=True, exist_ok=True)
    T0_inv = np.linalg.inv(sequence.poses[0])
    with open(out / "poses.txt", "w") as fh:
        for k, (scan, T) in enumerate(zip(sequence.scans, sequence.poses)):
            rec = np.zeros((len(scan), 4), dtype="<f4")
            rec[:, :3] = scan
            rec.tofile(out / "velodyne" / f"{k:06d}.bin")
            P = (T0_inv @ T)[:3]
            fh.write(" ".join(f"{v:.9e}" for v in P.ravel()) + "\n")
    (out / "times.txt").write_text("".join(f"{k / rate_hz:.6e}\n" for k in range(len(sequence.scans))))
    (out / "calib.txt").write_text("Tr: " + " ".join(f"{v:.6e}" for v in np.eye(4)[:3].ravel()) + "\n")
    write_manifest(out, str(sequence.meta.get("preset", "")), sequence.meta.get("seed"), "kitti",
                   {"frames": len(sequence.scans), "rate_hz": rate_hz, "scene": sequence.meta.get("scene", {}),
                    "sensor": sequence.meta.get("sensor", {})})
    return out


def read_kitti_poses(path: str | Path) -> list[np.ndarray]:
    """4x4 poses from a KITTI ``poses.txt`` (12 numbers per line)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"poses file not found: {p}")
    rows = np.loadtxt(p, ndmin=2)
    if rows.shape[1] != 12:
        raise ValueError(f"{p}: expected 12 numbers per line, got {rows.shape[1]}")
    out = []
    for r in rows:
        T = np.eye(4)
        T[:3] = r.reshape(3, 4)
        out.append(T)
    return out


def read_3dmatch_log(path: str | Path) -> list[tuple[int, int, int, np.ndarray]]:
    """Entries ``(i, j, n, T)`` of a 3DMatch ``gt.log``."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"gt.log not found: {p}")
    lines = [ln.split() for ln in p.read_text().splitlines() if ln.strip()]
    if len(lines) % 5:
        raise ValueError(f"{p}: a gt.log has 5 lines per pair, got {len(lines)} lines")
    out = []
    for k in range(0, len(lines), 5):
        i, j, n = (int(v) for v in lines[k][:3])
        out.append((i, j, n, np.array([[float(v) for v in row] for row in lines[k + 1:k + 5]])))
    return out


def write_manifest(out_dir: Path, preset: str, seed: Any, layout: str, extra: dict) -> Path:
    """``manifest.json``: the preset's description (sensor, scene, criteria), seed, layout and contents."""
    body = {"generator": "bufferx_o3d.sim", "layout": layout, "seed": seed}
    if preset:
        body.update(get_preset(preset).describe())
    body.update(extra)
    path = Path(out_dir) / MANIFEST
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(body, indent=1))
    return path
