"""Simulated drives for the pipelines' examples and tests: laps of one road loop, any sensor per drive.

Built from the simulator's public pieces (:mod:`bufferx_o3d.sim`: preset scene and trajectory, sensor
models, ray caster). A vehicle preset's trajectory laps a loop of its road network, so a drive longer
than one lap revisits places (loop closures), and two drives a lap apart are two sessions of the same
place, possibly with different sensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass
class SimulatedDrive:
    """Scans (sensor frame), ground-truth ``T_world_sensor`` poses and the sensor's name."""

    scans: list[np.ndarray]
    poses: list[np.ndarray]
    sensor: str


def lap_length(poses: Sequence[np.ndarray], min_frames: int = 30, radius: float = 3.0) -> int:
    """Frames until the trajectory first returns within ``radius`` m of its start (after ``min_frames``)."""
    pos = np.array([T[:3, 3] for T in poses])
    back = np.flatnonzero(np.linalg.norm(pos[min_frames:] - pos[0], axis=1) < radius)
    if back.size == 0:
        raise ValueError(f"the trajectory does not return to its start within {len(poses)} frames")
    return min_frames + int(back[0])


def simulate_drives(
    preset_name: str, drives: Sequence[tuple[str, int, int, int]], seed: int = 0
) -> list[SimulatedDrive]:
    """Drives through one scene of a vehicle preset, each ``(sensor, laps, offset, frames)``.

    A drive's first scan is ``offset`` frames after the start of lap ``laps`` of the looping
    trajectory: ``(s, 0, 0, n)`` starts at the beginning, ``(s, 1, 5, n)`` one lap later and 5 frames
    on, at nearly the place of frame 5 of the first. Raises ``ValueError`` for presets without
    looping trajectories.
    """
    from bufferx_o3d.sim import get_preset
    from bufferx_o3d.sim.generate import scene_rng
    from bufferx_o3d.sim.raycast import RayCaster
    from bufferx_o3d.sim.scenes.base import PlacementError
    from bufferx_o3d.sim.sensors import get_sensor

    preset = get_preset(preset_name)
    if not preset.revisit:
        raise ValueError(f"preset {preset_name!r} has no looping trajectories; use a vehicle preset (kitti-like, ...)")
    longest = max(laps * 400 + offset + frames for _, laps, offset, frames in drives)
    for index in range(20):
        rng = scene_rng(seed, index)
        scene = preset.scene(rng)
        try:
            path = preset.trajectory(scene, int(longest) + 400, rng, loop=True)
            lap = lap_length(path)
        except (PlacementError, ValueError):
            continue
        if any(laps * lap + offset + frames > len(path) for _, laps, offset, frames in drives):
            continue
        caster = RayCaster(scene.mesh)
        out = []
        for name, laps, offset, frames in drives:
            sensor = get_sensor(name)
            first = laps * lap + offset
            poses = path[first : first + frames]
            out.append(SimulatedDrive([sensor.scan(caster, T, rng) for T in poses], poses, name))
        return out
    raise ValueError(f"preset {preset_name!r}: no scene could host the requested drives")
