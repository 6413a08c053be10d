"""Entry points: pairs and sequences for a preset, seeded and reproducible."""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .acquisition import fragment_pairs, scan_pairs
from .fusion import fuse_fragment
from .pairs import ScanPair, ScanSequence
from .presets import Preset, get_preset
from .raycast import RayCaster
from .scenes.base import PlacementError, Scene
from .sensors import RangeSensor, get_sensor
from .trajectories import clear_of_objects, handheld_trajectory


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of scene ``index`` of a dataset seeded with ``seed`` (independent streams)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def _sensors(preset: Preset, rng: np.random.Generator) -> tuple[RangeSensor, RangeSensor]:
    """The (source, target) sensors of a scene: one model, or two different ones for heterogeneous pairs."""
    names = preset.sensors
    if preset.heterogeneous:
        a, b = rng.choice(len(names), 2, replace=False)
        return get_sensor(names[int(a)]), get_sensor(names[int(b)])
    s = get_sensor(names[int(rng.integers(0, len(names)))])
    return s, s


def platform_poses(preset: Preset, scene: Scene, n_poses: int, rng: np.random.Generator, **kwargs) -> list[np.ndarray]:
    """``n_poses`` poses of the preset's platform (its ``trajectory``) in ``scene``, none inside an object
    (:func:`~.trajectories.clear_of_objects`)."""
    return clear_of_objects(scene, lambda: preset.trajectory(scene, n_poses, rng, **kwargs))


def _meta(preset: Preset, seed: int, index: int, scene: Scene) -> dict:
    return {"preset": preset.name, "seed": int(seed), "scene_index": index, "scene": scene.meta}


def generate_pairs(
    preset_name: str, n_pairs: int, seed: int = 0, progress: Optional[Callable[[int], None]] = None
) -> list[ScanPair]:
    """``n_pairs`` pairs of the preset, drawn from as many scenes as needed (same seed, same output).

    ``progress`` is called with the number of pairs made so far after each scene.
    """
    if n_pairs < 1:
        raise ValueError(f"n_pairs must be >= 1, got {n_pairs}")
    preset = get_preset(preset_name)
    pairs: list[ScanPair] = []
    max_scenes = 10 * n_pairs + 20
    for index in range(max_scenes):
        rng = scene_rng(seed, index)
        scene = preset.scene(rng)
        meta = _meta(preset, seed, index, scene)
        want = min(preset.pairs_per_scene, n_pairs - len(pairs))
        source_sensor, target_sensor = _sensors(preset, rng)
        try:
            if preset.acquisition == "fragments":
                new = fragment_pairs(
                    scene,
                    source_sensor,
                    rng,
                    frames=preset.frames,
                    stride=preset.stride,
                    max_fragments=preset.max_fragments,
                    overlap=preset.overlap,
                    max_pairs=want,
                    voxel_size=preset.fusion_voxel,
                    criteria=preset.criteria,
                    meta=meta,
                )
            else:
                poses = platform_poses(preset, scene, preset.poses_per_scene(), rng)
                new = scan_pairs(
                    scene,
                    (source_sensor, target_sensor),
                    poses,
                    rng,
                    tau_dist=preset.tau_dist,
                    overlap=preset.overlap,
                    overlap_voxel=preset.overlap_voxel,
                    max_pairs=want,
                    criteria=preset.criteria,
                    meta=meta,
                )
        except PlacementError:
            continue  # no room for the platform in this scene: draw the next one
        pairs += new
        if progress is not None:
            progress(len(pairs))
        if len(pairs) >= n_pairs:
            return pairs
    raise ValueError(f"preset {preset.name!r}: only {len(pairs)} of {n_pairs} pairs found in {max_scenes} scenes")


def generate_sequence(
    preset_name: str, n_frames: int, seed: int = 0, progress: Optional[Callable[[int], None]] = None
) -> ScanSequence:
    """``n_frames`` consecutive scans (or fused fragments) of one scene with their ``T_world_sensor`` poses.

    Vehicle presets lap a loop of the road network, so long sequences revisit places (loop closures).
    ``progress`` is called with the number of frames made so far.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    preset = get_preset(preset_name)
    for index in range(50):
        rng = scene_rng(seed, index)
        scene = preset.scene(rng)
        sensor = _sensors(preset, rng)[0]
        try:
            if preset.acquisition == "fragments":
                n_path = preset.stride * (n_frames - 1) + preset.frames
                path = clear_of_objects(scene, lambda: handheld_trajectory(scene, n_path, rng))
                chunks = [path[k * preset.stride : k * preset.stride + preset.frames] for k in range(n_frames)]
                poses = [c[0] for c in chunks]
            else:
                kwargs = {"loop": True} if preset.revisit else {}
                poses = platform_poses(preset, scene, n_frames, rng, **kwargs)
        except PlacementError:
            continue
        caster = RayCaster(scene.mesh)
        scans = []
        for k in range(n_frames):
            if preset.acquisition == "fragments":
                scans.append(fuse_fragment(caster, sensor, chunks[k], rng, preset.fusion_voxel))
            else:
                scans.append(sensor.scan(caster, poses[k], rng))
            if progress is not None:
                progress(k + 1)
        meta = {**_meta(preset, seed, index, scene), "sensor": sensor.describe(), "criteria": dict(preset.criteria)}
        return ScanSequence(scans=scans, poses=poses, meta=meta)
    raise ValueError(f"preset {preset.name!r}: no scene could host a trajectory of {n_frames} frames")
