"""Sensor platforms and their trajectories: smooth 6-DoF paths as lists of 4x4 ``T_world_sensor``."""

from __future__ import annotations

import numpy as np

from .scenes.base import Scene


def look_at(position: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Camera pose (x right, y down, z forward) at ``position`` looking at ``target``, z-up world."""
    z = np.asarray(target, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = position
    return T


def catmull_rom(points: np.ndarray, samples_per_segment: int = 20) -> np.ndarray:
    """A smooth curve through ``points`` (K, D), K >= 2 (centripetal-free uniform Catmull-Rom)."""
    p = np.asarray(points, dtype=np.float64)
    p = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
    s = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
    out = []
    for i in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[i - 1], p[i], p[i + 1], p[i + 2]
        out.append(0.5 * ((2 * p1) + (-p0 + p2) * s + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2
                          + (-p0 + 3 * p1 - 3 * p2 + p3) * s**3))
    out.append(p[-2:-1])
    return np.concatenate(out)


def resample_by_arc_length(curve: np.ndarray, step: float, n: int) -> np.ndarray:
    """``n`` points ``step`` apart (arc length, measured on the first two or three columns' xy)."""
    seg = np.linalg.norm(np.diff(curve[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    want = np.arange(n) * step
    if want[-1] > s[-1]:
        raise ValueError("the path is shorter than the trajectory asked for")
    return np.stack([np.interp(want, s, curve[:, k]) for k in range(curve.shape[1])], axis=1)


def smooth_noise(rng: np.random.Generator, s: np.ndarray, wavelength: tuple[float, float], amplitude: float,
                 terms: int = 4) -> np.ndarray:
    """A smooth random signal over ``s``: a sum of sinusoids with random wavelengths and phases."""
    lam = rng.uniform(*wavelength, terms)
    phase = rng.uniform(0, 2 * np.pi, terms)
    amp = rng.uniform(0.5, 1.0, terms)
    amp *= amplitude / np.sqrt(np.sum(amp**2) / 2)
    return (amp[None] * np.sin(2 * np.pi * s[:, None] / lam[None] + phase[None])).sum(axis=1)


def random_walk(rng: np.random.Generator, scene: Scene, length: float, hop: tuple[float, float]) -> np.ndarray:
    """Waypoints (xy) of a walk through ``scene.free`` whose straight hops stay in free space."""
    if scene.free is None:
        raise ValueError(f"scene {scene.kind!r} has no free space for a walking platform")
    for _ in range(20):  # restart from elsewhere when a start lies in a pocket of free space
        pts = [scene.free.sample(rng, 1)[0]]
        total, stuck = 0.0, 0
        while total < length and stuck < 200:
            a = rng.uniform(0, 2 * np.pi)
            if len(pts) > 1 and rng.random() < 0.6:  # prefer keeping the heading
                prev = pts[-1] - pts[-2]
                a = np.arctan2(prev[1], prev[0]) + rng.normal(0, 0.8)
            q = pts[-1] + rng.uniform(*hop) * np.array([np.cos(a), np.sin(a)])
            if scene.free.segment_free(pts[-1], q):
                total += float(np.linalg.norm(q - pts[-1]))
                pts.append(q)
                stuck = 0
            else:
                stuck += 1
        if total >= length:
            return np.array(pts)
    raise ValueError("could not find a free path through the scene")


def handheld_trajectory(scene: Scene, n_frames: int, rng: np.random.Generator, step: float = 0.02,
                        height: tuple[float, float] = (1.1, 1.7)) -> list[np.ndarray]:
    """A person walking with a handheld camera that looks around the room (3DMatch / ScanNet style).

    The camera moves ``step`` metres per frame along a smooth path; it looks at a target point that
    drifts smoothly across the scene (so it mostly looks across the room), with a little roll.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    length = step * (n_frames + 2)
    way = random_walk(rng, scene, length + 1.0, (0.4, 2.0))
    path = resample_by_arc_length(catmull_rom(way, 40), step, n_frames)
    s = np.arange(n_frames) * step
    # look-at targets, one every 1.5-3.5 m of path: mostly furniture, else a free spot; interpolated
    lo, hi = scene.mesh.bounds()
    knots = np.concatenate([[0.0], np.cumsum(rng.uniform(1.5, 3.5, int(s[-1] / 1.5) + 2))])
    targets = []
    for sk in knots:
        p = path[min(int(sk / step), n_frames - 1), :2]
        far = scene.landmarks[np.linalg.norm(scene.landmarks[:, :2] - p, axis=1) > 1.2]
        if len(far) and rng.random() < 0.8:
            q = far[int(rng.integers(0, len(far)))] + rng.normal(0, [0.3, 0.3, 0.2])
        else:
            for _ in range(50):
                xy = scene.free.sample(rng, 1)[0]
                if np.linalg.norm(xy - p) > 1.5:
                    break
            q = np.array([xy[0], xy[1], rng.uniform(0.3, min(1.8, hi[2] - 0.3))])
        targets.append(q)
    targets = np.array(targets)
    tgt = np.stack([np.interp(s, knots, targets[:, k]) for k in range(3)], axis=1)
    h = np.clip((height[0] + height[1]) / 2 + smooth_noise(rng, s, (1.5, 6.0), (height[1] - height[0]) / 3),
                *height)
    roll = smooth_noise(rng, s, (0.8, 4.0), 0.06)
    ground = scene.ground_height(path[:, :2])
    poses = []
    for k in range(n_frames):
        pos = np.array([path[k, 0], path[k, 1], ground[k] + h[k]])
        t_k = tgt[k]
        if np.linalg.norm(t_k[:2] - pos[:2]) < 0.3:  # passing under the target: keep looking ahead
            t_k = pos + np.array([*(path[min(k + 1, n_frames - 1), :2] - path[max(k - 1, 0), :2]), -0.01])
        poses.append(look_at(pos, t_k, roll[k]))
    return poses
