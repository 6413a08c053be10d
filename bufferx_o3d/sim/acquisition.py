"""How a preset acquires its data: fused handheld fragments (indoor) or single scans (LiDAR, TLS)."""

from __future__ import annotations

import numpy as np

from .fusion import fuse_fragment
from .overlap import compute_overlap
from .pairs import ScanPair, overlap_ok, relative_pose
from .raycast import RayCaster
from .scenes.base import Scene
from .sensors.depth_camera import DepthCamera
from .trajectories import handheld_trajectory


def fragment_pairs(scene: Scene, sensor: DepthCamera, rng: np.random.Generator, *, frames: int, stride: int,
                   max_fragments: int, overlap: tuple[float, float], max_pairs: int, voxel_size: float,
                   criteria: dict[str, float], meta: dict) -> list[ScanPair]:
    """Fuse fragments of ``frames`` frames (a new one every ``stride`` frames) along one handheld path and
    return up to ``max_pairs`` pairs whose overlap lies in ``overlap`` (earliest found first)."""
    caster = RayCaster(scene.mesh)
    poses = handheld_trajectory(scene, stride * (max_fragments - 1) + frames, rng)
    done: list[tuple[int, np.ndarray, np.ndarray]] = []  # (fragment index, cloud, T_world_fragment)
    pairs: list[ScanPair] = []
    for k in range(max_fragments):
        chunk = poses[k * stride: k * stride + frames]
        cloud = fuse_fragment(caster, sensor, chunk, rng, voxel_size)
        if len(cloud) < 1000:  # the camera looked at a wall from too close
            continue
        for i, other, T_other in done:
            T = relative_pose(chunk[0], T_other)
            ov = compute_overlap(cloud, other, T)
            if not overlap_ok(ov, overlap):
                continue
            pairs.append(ScanPair(source=cloud, target=other, T_gt=T, overlap=round(ov, 4), criteria=dict(criteria),
                                  meta={**meta, "source_fragment": k, "target_fragment": i,
                                        "T_world_source": chunk[0].tolist(), "T_world_target": T_other.tolist()}))
            if len(pairs) >= max_pairs:
                return pairs
        done.append((k, cloud, chunk[0]))
    return pairs
