"""Urban streets (KITTI / WOD-like): a grid of roads with curbs and sidewalks, facade-relief buildings
along the blocks, parked cars, trees, street lights, signs, poles, bins and bus stops; some blocks are parks.

The road surface is not a plane: each road is crowned (cross slope 1-2.5 %, so a car in its lane rolls by about
a degree, as on real roads) and the asphalt has a few centimetres of relief (wavelengths 1.5-8 m). A perfect plane
made every scan's ground rings identical in the sensor frame, which matched the scans at the identity translation.
Trees and lights stand at jittered, not exactly periodic, gaps.
"""

from __future__ import annotations

import numpy as np

from ..mesh import MeshBuilder
from . import props
from .base import FreeSpace, RoadGraph, Scene
from .buildings import building
from .terrain import HeightField, add_surface_mesh


class StreetSurface:
    """Road height ``z(x, y)``: a crown over each road of the grid (highest on the centre line, 0 at the
    gutters and beyond) plus a small random relief. Callable on (N, 2) arrays, as ``Scene.ground`` is."""

    def __init__(self, xs: np.ndarray, ys: np.ndarray, road_w: float, crown: float, relief: HeightField):
        self.xs, self.ys, self.half, self.crown, self.relief = np.asarray(xs), np.asarray(ys), road_w / 2, crown, relief

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        d = np.minimum(np.abs(xy[:, :1] - self.xs[None]).min(1), np.abs(xy[:, 1:] - self.ys[None]).min(1))
        return self.crown * np.clip(1.0 - (d / self.half) ** 2, 0.0, None) + self.relief(xy)


def build_streets(rng: np.random.Generator, size: float = 160.0) -> Scene:
    """A street grid about ``size`` metres across."""
    b = MeshBuilder()
    road_w = rng.uniform(7.0, 12.0)
    walk_w = rng.uniform(2.0, 4.0)
    curb = rng.uniform(0.1, 0.17)
    xs, ys = _lines(rng, size), _lines(rng, size)
    lo = np.array([xs[0] - road_w, ys[0] - road_w])
    hi = np.array([xs[-1] + road_w, ys[-1] + road_w])
    relief = HeightField.random(rng, rng.uniform(0.01, 0.025), (1.5, 8.0), terms=8)
    ground = StreetSurface(xs, ys, road_w, rng.uniform(0.01, 0.025) * road_w / 2, relief)
    add_surface_mesh(b, ground, lo, hi, cell=0.5)
    free = FreeSpace.empty(lo, hi, resolution=0.5)
    free.mark(lo, hi, True)
    landmarks = []
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            blo = np.array([xs[i] + road_w / 2, ys[j] + road_w / 2])
            bhi = np.array([xs[i + 1] - road_w / 2, ys[j + 1] - road_w / 2])
            b.add_box_minmax((blo[0], blo[1], 0.0), (bhi[0], bhi[1], curb))
            if rng.random() < 0.2:
                _park(b, rng, blo + walk_w, bhi - walk_w, curb)
            else:
                landmarks += _block_buildings(b, rng, blo + walk_w, bhi - walk_w, curb, free)
            _sidewalk_props(b, rng, blo, bhi, curb, walk_w)
    _parked_cars(b, rng, xs, ys, road_w)
    mesh = b.build()
    nodes = np.array([[x, y] for x in xs for y in ys])
    ny = len(ys)
    edges = [(i * ny + j, (i + 1) * ny + j) for i in range(len(xs) - 1) for j in range(ny)]
    edges += [(i * ny + j, i * ny + j + 1) for i in range(len(xs)) for j in range(ny - 1)]
    # The ego car drives right of the centre line, but never through the parked cars: their inner side lies up to
    # road_w / 2 - 2.35 m from the centre (a truck 2.5 m wide), and the sensor keeps 1 m (half a car) plus 0.3 m
    # of lane wander from it. Narrow streets are driven down the middle.
    roads = RoadGraph(nodes=nodes, edges=edges, lane_offset=float(np.clip(road_w / 2 - 3.65, 0.0, road_w / 4)))
    meta = {
        "scene": "streets",
        "size_m": [round(float(hi[0] - lo[0]), 1), round(float(hi[1] - lo[1]), 1)],
        "road_width_m": round(road_w, 2),
        "blocks": [len(xs) - 1, len(ys) - 1],
        "triangles": mesh.num_triangles,
    }
    meta["road_crown_m"] = round(float(ground.crown), 3)
    return Scene(
        kind="streets",
        mesh=mesh,
        free=free,
        roads=roads,
        meta=meta,
        ground=ground,
        landmarks=np.array(landmarks).reshape(-1, 3),
    )


def _lines(rng, size: float) -> np.ndarray:
    """Road centre lines: blocks of 35-80 m until ``size`` is covered."""
    out = [0.0]
    while out[-1] < size:
        out.append(out[-1] + rng.uniform(35.0, 80.0))
    return np.array(out) - out[-1] / 2


def _block_buildings(b: MeshBuilder, rng, lo: np.ndarray, hi: np.ndarray, z: float, free: FreeSpace) -> list:
    placed: list[tuple[np.ndarray, np.ndarray]] = []
    landmarks = []
    shops = bool(rng.random() < 0.5)
    for side in range(4):
        axis = side % 2  # 0: along x (south/north edge), 1: along y
        s, end = (lo[axis], hi[axis])
        while s < end - 6.0:
            w = min(rng.uniform(8.0, 28.0), end - s)
            d = rng.uniform(8.0, min(20.0, (hi[1 - axis] - lo[1 - axis]) / 2))
            h = rng.uniform(6.0, 30.0)
            if axis == 0:
                y0 = lo[1] if side == 0 else hi[1] - d
                blo, bhi = np.array([s, y0]), np.array([s + w, y0 + d])
            else:
                x0 = lo[0] if side == 1 else hi[0] - d
                blo, bhi = np.array([x0, s]), np.array([x0 + d, s + w])
            if all((blo >= phi - 0.01).any() or (bhi <= plo + 0.01).any() for plo, phi in placed):
                c = (blo + bhi) / 2
                size = bhi - blo
                b.add_builder(building(rng, size[0], size[1], h, ground_floor_shops=shops), offset=(c[0], c[1], z))
                placed.append((blo, bhi))
                free.mark(blo, bhi, False)
                landmarks.append([c[0], c[1], min(h, 4.0)])
            s += w + (rng.uniform(0.0, 6.0) if rng.random() < 0.5 else 0.0)
    return landmarks


def _park(b: MeshBuilder, rng, lo: np.ndarray, hi: np.ndarray, z: float) -> None:
    area = float(np.prod(hi - lo))
    for _ in range(int(area / rng.uniform(60.0, 150.0))):
        props.tree(b, rng, (*rng.uniform(lo, hi), z))
    for _ in range(int(area / 300.0)):
        props.bench(b, rng, (*rng.uniform(lo, hi), z), rng.uniform(0, np.pi))
        props.bush(b, rng, (*rng.uniform(lo, hi), z))
    if rng.random() < 0.6:
        props.fence(b, rng, (lo[0], lo[1], z), (hi[0], lo[1], z), 1.2)
        props.fence(b, rng, (lo[0], hi[1], z), (hi[0], hi[1], z), 1.2)


def _sidewalk_props(b: MeshBuilder, rng, lo: np.ndarray, hi: np.ndarray, z: float, walk_w: float) -> None:
    """Trees, lights, signs, poles, bins and bus stops along the four sidewalks of a block."""
    tree_gap = rng.uniform(7.0, 15.0) if rng.random() < 0.7 else 0.0
    for side in range(4):
        axis = side % 2
        a, e = lo[axis] + 1.0, hi[axis] - 1.0
        edge = lo[1 - axis] + 0.6 if side < 2 else hi[1 - axis] - 0.6
        yaw = 0.0 if axis == 0 else np.pi / 2
        arm_yaw = (-np.pi / 2, np.pi, np.pi / 2, 0.0)[side]  # towards the road

        def at(s: float) -> tuple[float, float, float]:
            return (s, edge, z) if axis == 0 else (edge, s, z)

        if tree_gap:
            for s in _jittered(rng, a + rng.uniform(0, tree_gap), e, tree_gap):
                props.tree(b, rng, at(s), scale=rng.uniform(0.6, 1.0), branches=False)
        for s in _jittered(rng, a + rng.uniform(0, 25.0), e, rng.uniform(20.0, 35.0)):
            props.streetlight(b, rng, at(s), arm_yaw)
        for _ in range(int(rng.poisson((e - a) / 30.0))):
            s = rng.uniform(a, e)
            k = rng.random()
            if k < 0.4:
                props.sign(b, rng, at(s), yaw)
            elif k < 0.7:
                props.pole(b, rng, at(s))
            elif k < 0.9:
                p = np.array(at(s))
                p[1 - axis] += (walk_w - 1.2) * (1 if side < 2 else -1)
                props.bin_(b, rng, p)
            else:
                p = np.array(at(s))
                p[1 - axis] += 0.9 * (1 if side < 2 else -1)
                props.bus_stop(b, rng, p, arm_yaw - np.pi / 2)


def _jittered(rng, start: float, end: float, gap: float) -> np.ndarray:
    """Positions about ``gap`` apart from ``start`` to ``end``, each moved by up to 15 % of the gap (planted
    rows are regular, not exactly periodic)."""
    s = np.arange(start, end, gap)
    return np.clip(s + rng.uniform(-0.15, 0.15, len(s)) * gap, start, end)


def _parked_cars(b: MeshBuilder, rng, xs: np.ndarray, ys: np.ndarray, road_w: float) -> None:
    """Cars parked along both curbs of every street segment, with gaps."""
    off = road_w / 2 - 1.1
    occupancy = rng.uniform(0.3, 0.8)
    for lines, other, axis in ((ys, xs, 0), (xs, ys, 1)):
        for c in lines:
            for k in range(len(other) - 1):
                a, e = other[k] + road_w / 2 + 3.0, other[k + 1] - road_w / 2 - 3.0
                for sgn in (-1, 1):
                    s = a
                    while s < e - 5.0:
                        if rng.random() < occupancy:
                            yaw = (0.0 if axis == 0 else np.pi / 2) + (np.pi if rng.random() < 0.5 else 0.0)
                            p = (s + 2.5, c + sgn * off, 0.0) if axis == 0 else (c + sgn * off, s + 2.5, 0.0)
                            props.car(b, rng, p, yaw + rng.normal(0, 0.03))
                        s += rng.uniform(5.5, 7.5)
