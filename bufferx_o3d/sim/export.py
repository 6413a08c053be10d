"""Writing simulated data in layouts real tools read: 3DMatch (``cloud_bin_*.ply`` + ``gt.log``), KITTI
odometry (``velodyne/*.bin`` + ``poses.txt``), and a JSON manifest per dataset."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..io import write_log, write_point_cloud, write_poses
from ..transforms import relative_pose
from .pairs import ScanPair, ScanSequence
from .presets import get_preset

MANIFEST = "manifest.json"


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
            write_point_cloud(folder / f"cloud_bin_{k}.ply", clouds[key], float32=True)
        log = {}
        for p in group:
            i, j = ids[_cloud_key(p, "target")], ids[_cloud_key(p, "source")]
            log[(i, j)] = p.T_gt
            records.append(
                {
                    "scene": folder.name,
                    "target": f"{folder.name}/cloud_bin_{i}.ply",
                    "source": f"{folder.name}/cloud_bin_{j}.ply",
                    "T_gt": np.asarray(p.T_gt).tolist(),
                    "overlap": p.overlap,
                    "criteria": p.criteria,
                    **{k: v for k, v in p.meta.items() if k in ("source_sensor", "target_sensor", "distance_m")},
                }
            )
        write_log(folder / "gt.log", log, len(ids))
        (folder / "scene.json").write_text(json.dumps(group[0].meta.get("scene", {}), indent=1))
    preset = str(pairs[0].meta.get("preset", ""))
    write_manifest(out, preset, seed if seed is not None else pairs[0].meta.get("seed"), "3dmatch", {"pairs": records})
    return out


def export_kitti(sequence: ScanSequence, out_dir: str | Path, rate_hz: float = 10.0) -> Path:
    """KITTI odometry layout: ``velodyne/000000.bin`` (float32 x y z intensity, intensity 0), ``poses.txt``
    (row-major 3x4 pose of each scan in the frame of scan 0: p_0 = P_k p_k), ``times.txt``, ``calib.txt``
    (identity ``Tr``: poses are given in the LiDAR frame), and the manifest."""
    if not sequence.scans:
        raise ValueError("the sequence has no scans")
    out = Path(out_dir)
    for k, scan in enumerate(sequence.scans):
        write_point_cloud(out / "velodyne" / f"{k:06d}.bin", scan)
    write_poses(out / "poses.txt", np.stack([relative_pose(T, sequence.poses[0]) for T in sequence.poses]))
    (out / "times.txt").write_text("".join(f"{k / rate_hz:.6e}\n" for k in range(len(sequence.scans))))
    (out / "calib.txt").write_text("Tr: " + " ".join(f"{v:.6e}" for v in np.eye(4)[:3].ravel()) + "\n")
    write_manifest(
        out,
        str(sequence.meta.get("preset", "")),
        sequence.meta.get("seed"),
        "kitti",
        {
            "frames": len(sequence.scans),
            "rate_hz": rate_hz,
            "scene": sequence.meta.get("scene", {}),
            "sensor": sequence.meta.get("sensor", {}),
        },
    )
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
