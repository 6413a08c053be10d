"""How a preset acquires its data: fused handheld fragments (indoor) or single scans (LiDAR, TLS)."""

from __future__ import annotations

import numpy as np

from ..transforms import relative_pose
from .fusion import fuse_fragment
from .overlap import compute_overlap
from .pairs import ScanPair, overlap_ok, pairs_by_distance
from .raycast import RayCaster
from .scenes.base import Scene
from .sensors.base import RangeSensor
from .sensors.depth_camera import DepthCamera
from .trajectories import clear_of_objects, handheld_trajectory


def fragment_pairs(
    scene: Scene,
    sensor: DepthCamera,
    rng: np.random.Generator,
    *,
    frames: int,
    stride: int,
    max_fragments: int,
    overlap: tuple[float, float],
    max_pairs: int,
    voxel_size: float,
    criteria: dict[str, float],
    meta: dict,
) -> list[ScanPair]:
    """Fuse fragments of ``frames`` frames (a new one every ``stride`` frames) along one handheld path and
    return up to ``max_pairs`` pairs whose overlap lies in ``overlap`` (earliest found first)."""
    caster = RayCaster(scene.mesh)
    poses = clear_of_objects(scene, lambda: handheld_trajectory(scene, stride * (max_fragments - 1) + frames, rng))
    done: list[tuple[int, np.ndarray, np.ndarray]] = []  # (fragment index, cloud, T_world_fragment)
    pairs: list[ScanPair] = []
    for k in range(max_fragments):
        chunk = poses[k * stride : k * stride + frames]
        cloud = fuse_fragment(caster, sensor, chunk, rng, voxel_size)
        if len(cloud) < 1000:  # the camera looked at a wall from too close
            continue
        for i, other, T_other in done:
            T = relative_pose(chunk[0], T_other)
            ov = compute_overlap(cloud, other, T)
            if not overlap_ok(ov, overlap):
                continue
            pairs.append(
                ScanPair(
                    source=cloud,
                    target=other,
                    T_gt=T,
                    overlap=round(ov, 4),
                    criteria=dict(criteria),
                    meta={
                        **meta,
                        "source_fragment": k,
                        "target_fragment": i,
                        "T_world_source": chunk[0].tolist(),
                        "T_world_target": T_other.tolist(),
                    },
                )
            )
            if len(pairs) >= max_pairs:
                return pairs
        done.append((k, cloud, chunk[0]))
    return pairs


def scan_pairs(
    scene: Scene,
    sensors: tuple[RangeSensor, RangeSensor],
    poses: list[np.ndarray],
    rng: np.random.Generator,
    *,
    tau_dist: float,
    overlap: tuple[float, float],
    overlap_voxel: float,
    max_pairs: int,
    criteria: dict[str, float],
    meta: dict,
) -> list[ScanPair]:
    """Pairs of single scans along ``poses``: by distance (``tau_dist`` > 0, the KITTI protocol) or else
    by overlap among nearby frames. The source is scanned by ``sensors[0]``, the target by
    ``sensors[1]`` (the same model, or two for heterogeneous pairs)."""
    caster = RayCaster(scene.mesh)
    cache: dict[tuple[int, str], np.ndarray] = {}  # one scan per (frame, sensor), shared by its pairs

    def scan(k: int, which: int) -> np.ndarray:
        key = (k, sensors[which].name)
        if key not in cache:
            cache[key] = sensors[which].scan(caster, poses[k], rng)
        return cache[key]

    if tau_dist > 0:
        candidates = pairs_by_distance(np.array([T[:3, 3] for T in poses]), tau_dist)
    else:
        candidates = [(i, j) for i in range(len(poses)) for j in range(i + 1, min(len(poses), i + 4))]
    pairs: list[ScanPair] = []
    for i, j in candidates:
        tgt, src = scan(i, 1), scan(j, 0)
        if len(src) < 100 or len(tgt) < 100:
            continue
        T = relative_pose(poses[j], poses[i])
        ov = compute_overlap(src, tgt, T, voxel_size=overlap_voxel)
        if tau_dist <= 0 and not overlap_ok(ov, overlap):
            continue
        pairs.append(
            ScanPair(
                source=src,
                target=tgt,
                T_gt=T,
                overlap=round(ov, 4),
                criteria=dict(criteria),
                meta={
                    **meta,
                    "source_frame": j,
                    "target_frame": i,
                    "source_sensor": sensors[0].name,
                    "target_sensor": sensors[1].name,
                    "distance_m": round(float(np.linalg.norm(poses[j][:3, 3] - poses[i][:3, 3])), 3),
                    "T_world_source": poses[j].tolist(),
                    "T_world_target": poses[i].tolist(),
                },
            )
        )
        if len(pairs) >= max_pairs:
            break
    return pairs
