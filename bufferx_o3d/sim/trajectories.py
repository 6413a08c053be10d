"""Sensor platforms and their trajectories: smooth 6-DoF paths as lists of 4x4 ``T_world_sensor``."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .mesh import rotation_xyz
from .raycast import RayCaster
from .scenes.base import PlacementError, RoadGraph, Scene


def clear_of_objects(scene: Scene, draw: Callable[[], list[np.ndarray]], attempts: int = 10) -> list[np.ndarray]:
    """The poses ``draw()`` returns, drawn again while a sensor position lies inside an object of ``scene``.

    The free-space map holds the objects' footprints only as each scene marked them, so a walk can still pass
    through a parked car, a cart through a cabinet, a tripod can stand in a bush: the scan taken there sees the
    inside of the object and nothing else. A trajectory clear the first time is kept as drawn (same poses, same
    random numbers used); after ``attempts`` blocked ones, :class:`PlacementError`.
    """
    caster = RayCaster(scene.mesh)
    for _ in range(attempts):
        poses = draw()
        if not caster.inside(np.array([T[:3, 3] for T in poses])).any():
            return poses
    raise PlacementError(f"every one of {attempts} trajectories drawn put a sensor inside an object of the scene")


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
    """A smooth curve through ``points`` (K, D), K >= 2 (uniform Catmull-Rom spline)."""
    p = np.asarray(points, dtype=np.float64)
    p = np.concatenate([2 * p[:1] - p[1:2], p, 2 * p[-1:] - p[-2:-1]])
    s = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)[:, None]
    out = []
    for i in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[i - 1], p[i], p[i + 1], p[i + 2]
        out.append(
            0.5
            * ((2 * p1) + (-p0 + p2) * s + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * s**3)
        )
    out.append(p[-2:-1])
    return np.concatenate(out)


def resample_by_arc_length(curve: np.ndarray, step: float, n: int) -> np.ndarray:
    """``n`` samples of ``curve`` spaced ``step`` apart in arc length (measured in xy, the first two columns)."""
    seg = np.linalg.norm(np.diff(curve[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    want = np.arange(n) * step
    if want[-1] > s[-1]:
        raise PlacementError("the path is shorter than the trajectory asked for")
    return np.stack([np.interp(want, s, curve[:, k]) for k in range(curve.shape[1])], axis=1)


def smooth_noise(
    rng: np.random.Generator, s: np.ndarray, wavelength: tuple[float, float], amplitude: float, terms: int = 4
) -> np.ndarray:
    """A smooth random signal over ``s``: a sum of sinusoids with random wavelengths and phases."""
    lam = rng.uniform(*wavelength, terms)
    phase = rng.uniform(0, 2 * np.pi, terms)
    amp = rng.uniform(0.5, 1.0, terms)
    amp *= amplitude / np.sqrt(np.sum(amp**2) / 2)
    return (amp[None] * np.sin(2 * np.pi * s[:, None] / lam[None] + phase[None])).sum(axis=1)


def random_walk(rng: np.random.Generator, scene: Scene, length: float, hop: tuple[float, float]) -> np.ndarray:
    """Waypoints (xy) of a walk through ``scene.free`` whose straight hops stay in free space."""
    if scene.free is None:
        raise PlacementError(f"scene {scene.kind!r} has no free space for a walking platform")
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
    raise PlacementError("could not find a free path through the scene")


def _in_sight(scene: Scene, p: np.ndarray, q: np.ndarray, short: float = 1.0) -> bool:
    """Free floor from ``p`` to ``short`` metres before ``q``: no wall (or tall obstacle) in between."""
    d = q - p
    n = float(np.linalg.norm(d))
    return n <= short or scene.free.segment_free(p, p + d * (1.0 - short / n))


def handheld_trajectory(
    scene: Scene, n_frames: int, rng: np.random.Generator, step: float = 0.02, height: tuple[float, float] = (1.1, 1.7)
) -> list[np.ndarray]:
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
        far = [q for q in scene.landmarks if np.linalg.norm(q[:2] - p) > 1.2 and _in_sight(scene, p, q[:2])]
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
    h = np.clip((height[0] + height[1]) / 2 + smooth_noise(rng, s, (1.5, 6.0), (height[1] - height[0]) / 3), *height)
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


def pose_from_ypr(position: np.ndarray, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Body pose (x forward, y left, z up) at ``position`` with the given yaw, pitch and roll."""
    T = np.eye(4)
    T[:3, :3] = rotation_xyz(roll, pitch, yaw)
    T[:3, 3] = position
    return T


def _smooth_polyline(points: np.ndarray, window: int) -> np.ndarray:
    """Moving average that keeps the end points (rounds corners with a radius of about window/2 samples)."""
    if window < 2 or len(points) <= window:
        return points
    pad = window // 2
    padded = np.concatenate([np.repeat(points[:1], pad, 0), points, np.repeat(points[-1:], pad, 0)])
    kernel = np.ones(window) / window
    return np.stack(
        [np.convolve(padded[:, k], kernel, mode="same")[pad : pad + len(points)] for k in range(points.shape[1])],
        axis=1,
    )


def _densify(points: np.ndarray, step: float) -> np.ndarray:
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        s = np.arange(1, n + 1)[:, None] / n
        out.append(a + (b - a) * s)
    return np.concatenate(out)


def _terrain_attitude(scene: Scene, xy: np.ndarray, yaw: np.ndarray, base: float) -> tuple[np.ndarray, np.ndarray]:
    """Pitch and roll of a platform with a ``base``-metre wheelbase standing on the scene's ground."""
    f = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    left = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
    h = scene.ground_height
    pitch = -np.arctan2(h(xy + f * base / 2) - h(xy - f * base / 2), base)
    roll = np.arctan2(h(xy + left * base / 2) - h(xy - left * base / 2), base)
    return pitch, roll


def graph_walk(rng: np.random.Generator, graph: RoadGraph, length: float, loop: bool = False) -> np.ndarray:
    """Node positions of a drive of at least ``length`` metres: turns chosen at random at junctions (no
    U-turns unless at a dead end), or, with ``loop``, laps of one cycle of the network (revisits)."""
    start = int(rng.integers(0, len(graph.nodes)))
    if loop:
        cycle = _shortest_cycle(graph, start, rng)
        lap = float(sum(np.linalg.norm(graph.nodes[a] - graph.nodes[b]) for a, b in zip(cycle, cycle[1:])))
        laps = int(np.ceil(length / max(lap, 1e-6))) + 1
        seq = cycle[:1] + cycle[1:] * laps
    else:
        seq, total, prev = [start], 0.0, -1
        while total < length:
            nb = graph.neighbours(seq[-1])
            if not nb:
                raise PlacementError("the road network has an isolated node")
            options = [n for n in nb if n != prev] or nb
            cur = seq[-1]
            if prev >= 0 and rng.random() < 0.5:  # prefer going straight on
                heading = graph.nodes[cur] - graph.nodes[prev]
                options = [
                    max(
                        options,
                        key=lambda n: float(
                            np.dot(graph.nodes[n] - graph.nodes[cur], heading)
                            / (np.linalg.norm(graph.nodes[n] - graph.nodes[cur]) + 1e-9)
                        ),
                    )
                ]
            nxt = options[int(rng.integers(0, len(options)))]
            total += float(np.linalg.norm(graph.nodes[nxt] - graph.nodes[cur]))
            prev = cur
            seq.append(nxt)
    return graph.nodes[seq]


def _shortest_cycle(graph: RoadGraph, start: int, rng: np.random.Generator) -> list[int]:
    """The node sequence of a short cycle through ``start`` (breadth-first search avoiding one edge)."""
    nbs = graph.neighbours(start)
    for first in [nbs[k] for k in rng.permutation(len(nbs))]:
        parent = {first: -1}
        frontier = [first]
        while frontier:
            nxt = []
            for u in frontier:
                for v in graph.neighbours(u):
                    if v == start and u != first:
                        path = [u]
                        while parent[path[-1]] != -1:
                            path.append(parent[path[-1]])
                        return [start, *path[::-1], start]
                    if v != start and v not in parent:
                        parent[v] = u
                        nxt.append(v)
            frontier = nxt
    raise PlacementError("the road network has no cycle to drive around")


def vehicle_trajectory(
    scene: Scene,
    n_frames: int,
    rng: np.random.Generator,
    spacing: float = 1.0,
    height: float = 1.73,
    loop: bool = False,
    speed_jitter: float = 0.15,
    lane_wander: float = 0.15,
    suspension_deg: float = 0.25,
    nodes: np.ndarray | None = None,
) -> list[np.ndarray]:
    """A car driving on ``scene.roads`` in the right lane, about one pose every ``spacing`` metres (KITTI:
    ~1 m at 10 Hz), sensor ``height`` m above the road, pitched and rolled by the terrain. ``nodes`` (xy of
    road-graph nodes, in driving order) gives the route; by default a random walk (or, with ``loop``, laps).

    As a real car does, it changes speed (the gap between poses varies by ``speed_jitter``, smoothly),
    wanders within its lane (``lane_wander`` m) and pitches and rolls on its suspension
    (``suspension_deg``), so that two scans ten poses apart differ by more than an exact translation.
    """
    if scene.roads is None:
        raise PlacementError(f"scene {scene.kind!r} has no road network for a vehicle")
    length = spacing * (1 + speed_jitter) * (n_frames + 1) + 30.0
    if nodes is None:
        nodes = graph_walk(rng, scene.roads, length, loop)
    path = _smooth_polyline(_densify(nodes, 0.5), 25)
    tangent = np.gradient(path, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    wander = (
        np.clip(lane_wander * smooth_noise(rng, arc, (40.0, 120.0), 1.0), -2 * lane_wander, 2 * lane_wander)
        if lane_wander > 0
        else 0.0
    )
    path = (
        path
        + np.stack([tangent[:, 1], -tangent[:, 0]], axis=1) * np.asarray(scene.roads.lane_offset + wander)[..., None]
    )
    steps = (
        spacing
        * (1.0 + speed_jitter * np.clip(smooth_noise(rng, np.arange(n_frames) * spacing, (15.0, 60.0), 1.0), -1.5, 1.5))
        if speed_jitter > 0
        else None
    )
    if steps is None:
        xy = resample_by_arc_length(path, spacing, n_frames)
    else:
        xy = _resample_at(path, np.concatenate([[0.0], np.cumsum(steps[:-1])]))
    d = np.gradient(xy, axis=0) if n_frames > 1 else np.array([[1.0, 0.0]])
    yaw = np.arctan2(d[:, 1], d[:, 0])
    pitch, roll = _terrain_attitude(scene, xy, yaw, 2.7)
    if suspension_deg > 0:
        s = np.arange(n_frames) * spacing
        pitch = pitch + np.radians(suspension_deg) * smooth_noise(rng, s, (3.0, 20.0), 1.0)
        roll = roll + np.radians(suspension_deg) * smooth_noise(rng, s, (3.0, 20.0), 1.0)
    z = scene.ground_height(xy) + height
    return [pose_from_ypr(np.array([xy[k, 0], xy[k, 1], z[k]]), yaw[k], pitch[k], roll[k]) for k in range(n_frames)]


def _resample_at(curve: np.ndarray, arc_lengths: np.ndarray) -> np.ndarray:
    """Points of ``curve`` at the given arc lengths (xy), like :func:`resample_by_arc_length` with uneven steps."""
    seg = np.linalg.norm(np.diff(curve[:, :2], axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if arc_lengths[-1] > s[-1]:
        raise PlacementError("the path is shorter than the trajectory asked for")
    return np.stack([np.interp(arc_lengths, s, curve[:, k]) for k in range(curve.shape[1])], axis=1)


def ground_robot_trajectory(
    scene: Scene,
    n_frames: int,
    rng: np.random.Generator,
    spacing: float,
    height: float,
    jitter_deg: float = 0.0,
    bob: float = 0.0,
    bob_wavelength: float = 0.7,
    yaw_wobble_deg: float = 0.0,
) -> list[np.ndarray]:
    """A platform walking/rolling through ``scene.free``: wheeled robots (roll/pitch ``jitter_deg``), legged
    robots (``bob`` m of vertical bobbing per ``bob_wavelength`` m of gait), carts, handheld LiDARs
    (``yaw_wobble_deg`` of look-around)."""
    length = spacing * (n_frames + 2)
    way = random_walk(rng, scene, length + 5.0, (3.0, 12.0))
    xy = resample_by_arc_length(_smooth_polyline(_densify(way, 0.25), 9), spacing, n_frames)
    d = np.gradient(xy, axis=0) if n_frames > 1 else np.array([[1.0, 0.0]])
    s = np.arange(n_frames) * spacing
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0])) + np.radians(yaw_wobble_deg) * smooth_noise(rng, s, (3, 15), 1.0)
    pitch, roll = _terrain_attitude(scene, xy, yaw, 0.5)
    j = np.radians(jitter_deg)
    pitch = pitch + j * smooth_noise(rng, s, (0.3, 2.0), 1.0) + bob * 2 * np.cos(2 * np.pi * s / bob_wavelength)
    roll = roll + j * smooth_noise(rng, s, (0.3, 2.0), 1.0) + bob * np.sin(np.pi * s / bob_wavelength)
    z = scene.ground_height(xy) + height + bob * np.sin(2 * np.pi * s / bob_wavelength)
    return [pose_from_ypr(np.array([xy[k, 0], xy[k, 1], z[k]]), yaw[k], pitch[k], roll[k]) for k in range(n_frames)]


def tripod_stations(
    scene: Scene,
    n_stations: int,
    rng: np.random.Generator,
    spacing: tuple[float, float],
    height: tuple[float, float] = (1.0, 1.7),
) -> list[np.ndarray]:
    """Static scanner stations ``spacing`` metres apart along a walk, level, at a random heading each."""
    if n_stations < 1:
        raise ValueError(f"n_stations must be >= 1, got {n_stations}")
    way = random_walk(rng, scene, spacing[1] * n_stations, spacing)
    way = np.concatenate([way, way[::-1][1:]])[:n_stations] if len(way) < n_stations else way[:n_stations]
    z = scene.ground_height(way) + rng.uniform(*height, len(way))
    return [pose_from_ypr(np.array([p[0], p[1], zk]), rng.uniform(-np.pi, np.pi)) for p, zk in zip(way, z)]


def orbit_views(
    scene: Scene,
    n_views: int,
    rng: np.random.Generator,
    distance: tuple[float, float],
    step_deg: tuple[float, float] = (25.0, 60.0),
    elevation_deg: tuple[float, float] = (10.0, 60.0),
) -> list[np.ndarray]:
    """Camera poses around an object (turntable / hand-held scanner): azimuth advances ``step_deg`` per
    view, elevation and distance vary; every camera looks at the object's centre."""
    centre = scene.landmarks[0] if len(scene.landmarks) else np.zeros(3)
    az = rng.uniform(0, 2 * np.pi) + np.cumsum(np.radians(rng.uniform(*step_deg, n_views)))
    poses = []
    for a in az:
        el = np.radians(rng.uniform(*elevation_deg))
        r = rng.uniform(*distance)
        pos = centre + r * np.array([np.cos(el) * np.cos(a), np.cos(el) * np.sin(a), np.sin(el)])
        poses.append(look_at(pos, centre + rng.normal(0, 0.01, 3), rng.normal(0, 0.1)))
    return poses
