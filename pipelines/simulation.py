"""Simulated drives for the pipelines' examples and tests: laps of one road loop, any sensor per drive.

Built from the simulator's public pieces (:mod:`bufferx_o3d.sim`: preset scene and trajectory, sensor
models, ray caster). A vehicle preset's trajectory laps a loop of its road network, so a drive longer
than one lap revisits places (loop closures), and two drives a lap apart are two sessions of the same
place, possibly with different sensors.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np


@dataclass
class SimulatedDrive:
    """Scans (sensor frame), ground-truth ``T_world_sensor`` poses and the sensor's name; ``lap``: frames of one
    lap of the looping trajectory (``None`` for drives that do not loop)."""

    scans: list[np.ndarray]
    poses: list[np.ndarray]
    sensor: str
    lap: Optional[int] = None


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
    from bufferx_o3d.sim.raycast import RayCaster
    from bufferx_o3d.sim.sensors import get_sensor

    scene, path, lap, rng = _plan_laps(preset_name, drives, seed)
    caster = RayCaster(scene.mesh)
    out = []
    for name, laps, offset, frames in drives:
        sensor = get_sensor(name)
        first = laps * lap + offset
        poses = path[first : first + frames]
        out.append(SimulatedDrive([sensor.scan(caster, T, rng) for T in poses], poses, name, lap))
    return out


def lap_frames(preset_name: str, seed: int = 0, frames: int = 200) -> int:
    """Frames of one lap of the trajectory :func:`simulate_drives` drives for ``seed`` (no scan is simulated)."""
    return _plan_laps(preset_name, [("", 0, 0, frames)], seed)[2]


def _plan_laps(preset_name: str, drives: Sequence[tuple[str, int, int, int]], seed: int):
    """``(scene, path, lap, rng)``: the first scene of the preset whose looping trajectory hosts every drive."""
    from bufferx_o3d.sim import get_preset
    from bufferx_o3d.sim.generate import platform_poses, scene_rng
    from bufferx_o3d.sim.scenes.base import PlacementError

    preset = get_preset(preset_name)
    if not preset.revisit:
        raise ValueError(f"preset {preset_name!r} has no looping trajectories; use a vehicle preset (kitti-like, ...)")
    longest = max(laps * 400 + offset + frames for _, laps, offset, frames in drives)
    for index in range(20):
        rng = scene_rng(seed, index)
        scene = preset.scene(rng)
        try:
            path = platform_poses(preset, scene, int(longest) + 400, rng, loop=True)
            lap = lap_length(path)
        except (PlacementError, ValueError):
            continue
        if any(laps * lap + offset + frames > len(path) for _, laps, offset, frames in drives):
            continue
        return scene, path, lap, rng
    raise ValueError(f"preset {preset_name!r}: no scene could host the requested drives")


def drifted_odometry(
    poses: Sequence[np.ndarray], drift: float, seed: int = 0, direction_deg: float = 135.0
) -> list[np.ndarray]:
    """Ground-truth poses turned into odometry that drifts by about ``drift`` (a fraction) of the path, in
    translation and in yaw, as a LiDAR odometry does on a slope, in a corridor or with a sparse sensor: each step
    is pushed ``drift / 2`` of its length along a fixed world direction (``direction_deg`` in the x-y plane) and
    its heading turned ``drift`` degrees per metre (100 x drift %: 0.05 deg/m at 5 %), plus small random
    noise (0.2 % of the step, 0.01 deg). The first pose is kept. On the kitti-like lap of seed 0 (177 m) the
    position error where the lap closes is 1.06-1.09 x ``drift`` of the lap's path."""
    from bufferx_o3d.transforms import relative_pose

    if drift < 0:
        raise ValueError(f"drift must be >= 0, got {drift}")
    rng = np.random.default_rng(seed)
    a = np.radians(direction_deg)
    push = np.array([np.cos(a), np.sin(a), 0.0])
    out = [np.asarray(poses[0], dtype=np.float64).copy()]
    for prev, cur in zip(poses[:-1], poses[1:]):
        step = relative_pose(cur, prev)
        length = float(np.linalg.norm(step[:3, 3]))
        yaw = np.radians(drift * length + 0.01 * rng.normal())
        c, s = np.cos(yaw), np.sin(yaw)
        turn = np.eye(4)
        turn[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        noisy = step.copy()
        noisy[:3, 3] += 0.002 * length * rng.normal(size=3)
        noisy = noisy @ turn
        T = out[-1] @ noisy
        T[:3, 3] += 0.5 * drift * length * push
        out.append(T)
    return out


def injected_wrong_closures(poses: Sequence[np.ndarray], like, seed: int = 5) -> list:
    """Six wrong loop closures on a drive with ground truth ``poses``, each as confident as the closure ``like``
    (its fitness, RMSE and correspondence count; all marked verified): three random poses (up to 8 m off in x and
    y, any yaw) between random scans 30 or more frames and 20 m apart, and three look-alike places: two scans 25 m
    or more apart, 20-45 and 140-170 frames into the drive, claimed to be one place with ``like``'s pose, as a
    registration of two similar street corners returns. For the tests and benchmarks of loop-closure acceptance."""
    from .loop_closure import LoopClosure

    pos = np.array([np.asarray(T)[:3, 3] for T in poses])
    if len(pos) < 170:
        raise ValueError(f"injected_wrong_closures needs a drive of at least 170 poses, got {len(pos)}")
    rng = np.random.default_rng(seed)
    conf = (like.fitness, like.inlier_rmse, like.num_correspondences, True, "injected")
    wrong = []
    while len(wrong) < 3:
        i, j = sorted(int(x) for x in rng.integers(0, len(pos), size=2))
        if j - i >= 30 and np.linalg.norm(pos[i] - pos[j]) > 20.0:
            a = np.radians(rng.uniform(-180.0, 180.0))
            T = np.eye(4)
            T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
            T[:2, 3] = rng.uniform(-8.0, 8.0, size=2)
            wrong.append(LoopClosure(i, j, T, *conf))
    pairs = [(i, j) for i in range(20, 45, 3) for j in range(140, 170, 3) if np.linalg.norm(pos[i] - pos[j]) > 25.0]
    for i, j in pairs[:: max(1, len(pairs) // 3)][:3]:
        wrong.append(LoopClosure(i, j, np.asarray(like.T_i_j), *conf))
    return wrong


def simulate_shared_route_drives(
    preset_name: str, drives: Sequence[tuple[str, float, int, bool]], seed: int = 0, shared_length: float = 120.0
) -> list[SimulatedDrive]:
    """Drives through one scene of a vehicle preset whose routes share one stretch of street, each
    ``(sensor, before, frames, backwards)``: the drive takes its own random route for ``before`` metres, then the
    shared route (about ``shared_length`` m, the same for every drive; ``backwards``: in the other direction, in
    the other lane), then leaves on
    another random route of its own. Its own routes avoid the shared route's junctions and those of the drives
    before it where the road network allows, but may meet them by chance (as real drives through a city do): ground truth,
    not this layout, says where two drives overlap."""
    from bufferx_o3d.sim import get_preset
    from bufferx_o3d.sim.generate import platform_poses, scene_rng
    from bufferx_o3d.sim.raycast import RayCaster
    from bufferx_o3d.sim.scenes.base import PlacementError
    from bufferx_o3d.sim.sensors import get_sensor

    preset = get_preset(preset_name)
    if not preset.revisit:
        raise ValueError(f"preset {preset_name!r} has no road network; use a vehicle preset (kitti-like, ...)")
    for index in range(20):
        rng = scene_rng(seed, index)
        scene = preset.scene(rng)
        graph = scene.roads
        try:
            shared = _walk(rng, graph, int(rng.integers(0, len(graph.nodes))), shared_length, set())
            length = _route_length(graph.nodes[shared])
            routes, used = [], set(shared)
            for _, before, frames, backwards in drives:
                way = shared[::-1] if backwards else shared
                total = 1.3 * frames + 40.0
                walk_in = _walk(rng, graph, way[0], before, used, way[1])
                walk_out = _walk(rng, graph, way[-1], total - before - length, used | set(walk_in), way[-2])
                used |= set(walk_in) | set(walk_out)
                into = _cut_from_end(graph.nodes[walk_in][::-1], before)
                routes.append(np.concatenate([into[:-1], graph.nodes[way], graph.nodes[walk_out][1:]]))
            poses = [platform_poses(preset, scene, d[2], rng, nodes=r) for r, d in zip(routes, drives)]
        except (PlacementError, ValueError):
            continue
        caster = RayCaster(scene.mesh)
        return [
            SimulatedDrive([get_sensor(name).scan(caster, T, rng) for T in P], P, name)
            for P, (name, *_) in zip(poses, drives)
        ]
    raise ValueError(f"preset {preset_name!r}: no scene could host the requested drives")


def _route_length(xy: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0


def _cut_from_end(xy: np.ndarray, length: float) -> np.ndarray:
    """The last ``length`` metres of a polyline (the whole of it when shorter); a point inserted at the cut."""
    if length <= 0:
        return xy[-1:]
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    back = np.concatenate([[0.0], np.cumsum(seg[::-1])])[::-1]  # metres from each node to the end
    if back[0] <= length:
        return xy
    k = int(np.flatnonzero(back > length)[-1])  # the cut lies between nodes k and k + 1
    t = (back[k] - length) / seg[k]
    return np.concatenate([[xy[k] + t * (xy[k + 1] - xy[k])], xy[k + 1 :]])


def _walk(rng: np.random.Generator, graph, start: int, length: float, avoid: set, prev: int = -1) -> list[int]:
    """Node indices of a random drive of at least ``length`` m from ``start`` (no U-turns; nodes in ``avoid``
    left out where another way exists; straight on preferred half of the time, as the simulator's walks do)."""
    seq, total = [start], 0.0
    while total < length:
        cur = seq[-1]
        nb = graph.neighbours(cur)
        options = [n for n in nb if n != prev] or nb
        options = [n for n in options if n not in avoid and n not in seq] or options
        if prev >= 0 and rng.random() < 0.5:
            heading = graph.nodes[cur] - graph.nodes[prev]
            step = {n: graph.nodes[n] - graph.nodes[cur] for n in options}
            options = [max(options, key=lambda n: float(np.dot(step[n], heading) / (np.linalg.norm(step[n]) + 1e-9)))]
        nxt = options[int(rng.integers(0, len(options)))]
        total += float(np.linalg.norm(graph.nodes[nxt] - graph.nodes[cur]))
        prev = cur
        seq.append(nxt)
    return seq


def simulate_handheld(
    sensor: str = "os0_128", frames: int = 120, seed: int = 0, period: float = 0.5, max_yaw_rate_deg: float = 100.0
) -> SimulatedDrive:
    """A handheld LiDAR recording through one floor of a building (the TIERS-like interior): walked out at 1.2 m/s
    and back to the start, ``period`` seconds between scans, turns on the spot and look-arounds at up to
    ``max_yaw_rate_deg`` (:func:`handheld_lidar_trajectory`). The last scans revisit
    the first ones facing the same way, so a solid-state sensor has a loop to close too."""
    from bufferx_o3d.sim.generate import scene_rng
    from bufferx_o3d.sim.raycast import RayCaster
    from bufferx_o3d.sim.scenes.base import PlacementError
    from bufferx_o3d.sim.scenes.interiors import build_interior
    from bufferx_o3d.sim.sensors import get_sensor

    model = get_sensor(sensor)
    for index in range(20):
        rng = scene_rng(seed, index)
        scene = build_interior(rng)
        try:
            poses = handheld_lidar_trajectory(scene, frames, rng, 1.2 * period, max_yaw_rate_deg * period)
        except PlacementError:
            continue
        caster = RayCaster(scene.mesh)
        return SimulatedDrive([model.scan(caster, T, rng) for T in poses], poses, sensor)
    raise ValueError(f"no interior of seed {seed} hosts a handheld walk of {frames} frames")


def sweep_skewed(
    drive: SimulatedDrive, share: float, sweep_ns: int = 100_000_000
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each scan of ``drive`` as a spinning sensor sees it while it moves through its sweep (the simulator's scans are
    instantaneous): ``(points, times)`` with Ouster-like per-point times (uint32 ns over ``sweep_ns``, by azimuth). The
    sweep spans ``share`` of the motion since the scan before (1: a sweep per scan; 0.2: a 10 Hz sensor recorded at
    2 Hz), and the scan's pose is the sensor's at the sweep's end, as KISS-ICP deskews to."""
    from bufferx_o3d.transforms import inverse, motion_power

    out = []
    for k, pts in enumerate(drive.scans):
        delta = inverse(drive.poses[k - 1]) @ drive.poses[k] if k else np.eye(4)
        tau = (np.arctan2(pts[:, 1], pts[:, 0]) + np.pi) / (2 * np.pi)
        bins = np.minimum((tau * 64).astype(int), 63)  # the sweep in 64 steps of the motion
        seen = np.empty_like(pts)
        for b in np.unique(bins):
            at = bins == b
            S = inverse(motion_power(delta, share * ((b + 0.5) / 64 - 1.0)))
            seen[at] = pts[at] @ S[:3, :3].T + S[:3, 3]
        out.append((seen, (tau * sweep_ns).astype(np.uint32)))
    return out


def handheld_lidar_trajectory(
    scene: Any,
    n_frames: int,
    rng: np.random.Generator,
    step: float = 0.6,
    max_turn_deg: float = 50.0,
    glances: int = 3,
    height: tuple[float, float] = (1.2, 1.5),
) -> list[np.ndarray]:
    """A person carrying a LiDAR out along a walk through ``scene.free`` and back, with fast turns.

    ``step`` metres between scans (0.6 m: 1.2 m/s at 2 Hz); the person faces the way they walk, turns round on the
    spot at the far end, and again at the start, so the last scans revisit the first ones facing the same way. On
    the way ``glances`` look-arounds turn the sensor 60-150 deg aside and back. No turn exceeds ``max_turn_deg``
    between consecutive scans (50 deg: 100 deg/s at 2 Hz), but look-arounds and turns on the spot reach it.
    """
    from bufferx_o3d.sim.trajectories import (
        _densify,
        _smooth_polyline,
        pose_from_ypr,
        random_walk,
        resample_by_arc_length,
        smooth_noise,
    )

    if n_frames < 12:
        raise ValueError(f"a handheld walk out and back needs >= 12 frames, got {n_frames}")
    rate = np.radians(max_turn_deg)
    turn = int(np.ceil(np.pi / rate))  # frames of a half turn on the spot
    n_out = (n_frames - 2 * turn) // 2 + 1
    if n_out < 3:
        raise ValueError(f"{n_frames} frames are too few for a walk with two half turns of {turn} frames")
    way = random_walk(rng, scene, step * (n_out + 2) + 5.0, (3.0, 10.0))
    out = resample_by_arc_length(_smooth_polyline(_densify(way, 0.25), 9), step, n_out)
    d = np.gradient(out, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    # the heading of a walk can bend faster than the sensor may turn: the sensor follows it at most at that rate
    for k in range(1, n_out):
        heading[k] = heading[k - 1] + np.clip(heading[k] - heading[k - 1], -rate, rate)
    xy = [out, np.repeat(out[-1:], turn, 0), out[::-1][1:], np.repeat(out[:1], turn, 0)]
    yaw = [
        heading,
        heading[-1] + np.pi * np.arange(1, turn + 1) / turn,
        heading[::-1][1:] + np.pi,
        heading[0] + np.pi + np.pi * np.arange(1, turn + 1) / turn,
    ]
    xy, yaw = np.concatenate(xy)[:n_frames], np.concatenate(yaw)[:n_frames]
    n = len(xy)
    # look-arounds: aside at the full rate, a pause, and back, on the walking legs only
    walking = np.concatenate([np.arange(2, n_out - 4), np.arange(n_out + turn + 1, n - turn - 5)])
    for k in rng.choice(walking, size=min(glances, len(walking)), replace=False) if len(walking) else []:
        angle = np.radians(rng.uniform(60.0, 150.0)) * rng.choice([-1.0, 1.0])
        steps = int(np.ceil(abs(angle) / rate))
        profile = np.concatenate([np.arange(1, steps + 1) / steps, [1.0], np.arange(steps - 1, -1, -1) / steps])
        end = min(n, k + len(profile))
        yaw[k:end] += angle * profile[: end - k]
    for k in range(1, n):  # where look-arounds overlap a bend or each other, the sensor still turns at most the rate
        yaw[k] = yaw[k - 1] + np.clip(yaw[k] - yaw[k - 1], -rate, rate)
    s = np.arange(n) * step
    pitch = np.radians(2.0) * smooth_noise(rng, s, (4.0, 12.0), 1.0)  # a hand's tilt: a few degrees, slowly
    roll = np.radians(2.0) * smooth_noise(rng, s, (4.0, 12.0), 1.0)
    h = np.clip((height[0] + height[1]) / 2 + smooth_noise(rng, s, (2.0, 8.0), (height[1] - height[0]) / 3), *height)
    z = scene.ground_height(xy) + h
    return [pose_from_ypr(np.array([xy[k, 0], xy[k, 1], z[k]]), yaw[k], pitch[k], roll[k]) for k in range(n)]
