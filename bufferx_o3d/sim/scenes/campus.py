"""Campuses (KAIST / MIT / Oxford-like): buildings of several shapes on gentle terrain, a road loop with
cross roads, lawns with trees, lamp posts, benches, bushes, parked cars and bike racks."""

from __future__ import annotations

import numpy as np

from ..mesh import MeshBuilder, rotation_z
from . import props
from .base import FreeSpace, RoadGraph, Scene
from .buildings import building
from .terrain import HeightField


def build_campus(rng: np.random.Generator, size: float = 100.0) -> Scene:
    """A campus about ``size`` metres across (KAIST ~240 m, MIT / Oxford ~100 m)."""
    b = MeshBuilder()
    half = size / 2 + 20.0
    ground = HeightField.random(rng, rng.uniform(0.3, 1.2), (40.0, 160.0))
    lo, hi = np.array([-half, -half]), np.array([half, half])
    ground.add_mesh(b, lo, hi, cell=2.0)
    free = FreeSpace.empty(lo, hi, resolution=0.5)
    free.mark(lo + 2.0, hi - 2.0, True)
    roads, road_boxes = _roads(rng, size)
    road_w = 7.0
    for a, c in road_boxes:  # a low curb along each road edge
        _curbs(b, ground, a, c, road_w)
    occupied: list[tuple[np.ndarray, np.ndarray]] = []
    for a, c in road_boxes:
        lo_r, hi_r = np.minimum(a, c) - road_w / 2 - 1.0, np.maximum(a, c) + road_w / 2 + 1.0
        occupied.append((lo_r, hi_r))
    landmarks = []
    n_build = int(rng.integers(3, 5) * (size / 100.0) ** 2) + 2
    for _ in range(n_build * 10):
        if n_build == 0:
            break
        w, d = rng.uniform(12.0, min(50.0, 0.35 * size)), rng.uniform(10.0, min(30.0, 0.25 * size))
        c = rng.uniform(-size / 2 + 10, size / 2 - 10, 2)
        yaw = float(rng.choice([0.0, np.pi / 2])) + rng.normal(0, 0.05)
        blo, bhi = _footprint(c, w, d, yaw)
        if _overlaps(blo, bhi, occupied, 2.0):
            continue
        z = float(ground(np.array([c]))[0]) - 0.5
        h = rng.uniform(8.0, 25.0)
        b.add_builder(building(rng, w, d, h), rotation=rotation_z(yaw), offset=(c[0], c[1], z))
        occupied.append((blo, bhi))
        free.mark(blo, bhi, False)
        if rng.random() < 0.5:  # an L-shaped wing, where it keeps off the roads and the other buildings
            ww, wd = rng.uniform(8.0, 15.0), rng.uniform(10.0, 20.0)
            wing = building(rng, ww, wd, h * rng.uniform(0.5, 1.0))
            off = rotation_z(yaw) @ np.array([w / 2 - 5.0, d / 2 + 6.0, 0.0])
            wc = c + off[:2]
            wlo, whi = _footprint(wc, ww, wd, yaw)
            if not _overlaps(wlo, whi, occupied[:-1], 2.0):
                b.add_builder(wing, rotation=rotation_z(yaw), offset=(wc[0], wc[1], z))
                occupied.append((wlo, whi))
                free.mark(wlo, whi, False)
        landmarks.append([c[0], c[1], z + 3.0])
        n_build -= 1

    def spot(margin: float) -> np.ndarray | None:
        for _ in range(20):
            p = rng.uniform(-half + 3, half - 3, 2)
            if all(not ((p > olo - margin).all() and (p < ohi + margin).all()) for olo, ohi in occupied):
                return p
        return None

    area = (2 * half) ** 2
    for _ in range(int(area / rng.uniform(120.0, 300.0))):
        p = spot(1.0)
        if p is not None:
            props.tree(b, rng, (p[0], p[1], float(ground(p[None])[0])))
            free.mark(p - 0.5, p + 0.5, False)
    for kind in ("bench", "bush", "bin", "lamp", "pole", "sign"):
        for _ in range(int(area / rng.uniform(400.0, 1200.0))):
            p = spot(0.5)
            if p is None:
                continue
            g = (p[0], p[1], float(ground(p[None])[0]))
            yaw = rng.uniform(0, 2 * np.pi)
            if kind == "bench":
                props.bench(b, rng, g, yaw)
            elif kind == "bush":
                props.bush(b, rng, g)
            elif kind == "bin":
                props.bin_(b, rng, g)
            elif kind == "lamp":
                props.streetlight(b, rng, g, yaw)
            elif kind == "pole":
                props.pole(b, rng, g)
            else:
                props.sign(b, rng, g, yaw)
            free.mark(p - 0.6, p + 0.6, False)
    _road_side(b, rng, ground, road_boxes, road_w)
    mesh = b.build()
    meta = {
        "scene": "campus",
        "size_m": [round(2 * half, 1), round(2 * half, 1)],
        "buildings": len(landmarks),
        "triangles": mesh.num_triangles,
    }
    return Scene(
        kind="campus",
        mesh=mesh,
        free=free.eroded(1.0),
        roads=roads,
        meta=meta,
        ground=ground,
        landmarks=np.array(landmarks).reshape(-1, 3),
    )


def _footprint(centre: np.ndarray, w: float, d: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """The axis-aligned box holding a ``w`` x ``d`` rectangle turned by ``yaw`` about ``centre``."""
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    half = np.array([c * w / 2 + s * d / 2, s * w / 2 + c * d / 2])
    return centre - half, centre + half


def _overlaps(lo: np.ndarray, hi: np.ndarray, boxes: list[tuple[np.ndarray, np.ndarray]], margin: float) -> bool:
    return any((lo < ohi + margin).all() and (hi > olo - margin).all() for olo, ohi in boxes)


def _roads(rng, size: float) -> tuple[RoadGraph, list[tuple[np.ndarray, np.ndarray]]]:
    """A rectangular ring road near the edge and one or two cross roads."""
    r = size / 2 - rng.uniform(2.0, 6.0)
    xs = [-r, r]
    ys = [-r, r]
    if rng.random() < 0.8:
        xs.insert(1, rng.uniform(-0.3, 0.3) * size)
    if rng.random() < 0.5:
        ys.insert(1, rng.uniform(-0.3, 0.3) * size)
    nodes = np.array([[x, y] for x in xs for y in ys])
    ny = len(ys)
    edges = []
    for i in range(len(xs)):
        for j in range(ny):
            k = i * ny + j
            if j + 1 < ny:
                edges.append((k, k + 1))
            if i + 1 < len(xs):
                edges.append((k, k + ny))
    segs = [(nodes[a], nodes[c]) for a, c in edges]
    return RoadGraph(nodes=nodes, edges=edges, lane_offset=1.75), segs


def _curbs(b: MeshBuilder, ground: HeightField, a: np.ndarray, c: np.ndarray, width: float) -> None:
    d = c - a
    L = float(np.linalg.norm(d))
    u = d / L
    n = np.array([-u[1], u[0]])
    for s in np.arange(0.0, L, 4.0):
        for side in (-1, 1):
            p = a + u * (s + 2.0) + n * side * width / 2
            z = float(ground(p[None])[0])
            b.add_box(
                (p[0], p[1], z + 0.02), (4.0 * abs(u[0]) + 0.15 * abs(n[0]), 4.0 * abs(u[1]) + 0.15 * abs(n[1]), 0.3)
            )


def _road_side(b: MeshBuilder, rng, ground: HeightField, segs, width: float) -> None:
    """Parked cars and lamp posts along the roads."""
    for a, c in segs:
        d = c - a
        L = float(np.linalg.norm(d))
        u = d / L
        n = np.array([-u[1], u[0]])
        yaw = float(np.arctan2(u[1], u[0]))
        for s in np.arange(8.0, L - 8.0, rng.uniform(25.0, 40.0)):
            p = a + u * s + n * (width / 2 + 1.0)
            props.streetlight(b, rng, (p[0], p[1], float(ground(p[None])[0])), yaw + np.pi / 2)
        if rng.random() < 0.5:
            s0 = rng.uniform(10.0, max(10.5, L - 40.0))
            for k in range(int(rng.integers(2, 8))):
                p = a + u * (s0 + 6.0 * k) - n * (width / 2 + 2.5)
                props.car(b, rng, (p[0], p[1], float(ground(p[None])[0])), yaw + rng.normal(0, 0.05))
