"""Forests (ETH-like): uneven ground, leaning trunks with branches and crowns, bushes, rocks and fallen
logs; optionally a park with a gazebo and a path (ETH 'gazebo' sequences)."""

from __future__ import annotations

import numpy as np

from ..mesh import MeshBuilder
from . import props
from .base import FreeSpace, Scene
from .terrain import HeightField


def build_forest(rng: np.random.Generator, size: float = 85.0, gazebo: bool | None = None) -> Scene:
    """A forest patch about ``size`` metres across; ``gazebo`` adds a pavilion clearing (random when None)."""
    if gazebo is None:
        gazebo = bool(rng.random() < 0.4)
    b = MeshBuilder()
    half = size / 2
    ground = HeightField.random(rng, rng.uniform(0.6, 2.5), (12.0, 70.0), terms=8)
    lo, hi = np.array([-half, -half]), np.array([half, half])
    ground.add_mesh(b, lo, hi, cell=1.0)
    free = FreeSpace.empty(lo, hi, resolution=0.25)
    free.mark(lo + 1.0, hi - 1.0, True)
    clearing = np.zeros(2), 0.0
    if gazebo:
        c = rng.uniform(-0.2, 0.2, 2) * size
        r = rng.uniform(3.0, 5.0)
        _gazebo(b, rng, c, r, float(ground(c[None])[0]))
        free.mark(c - r - 0.3, c + r + 0.3, False)
        clearing = c, r + rng.uniform(8.0, 15.0)
    density = rng.uniform(1 / 60.0, 1 / 25.0) * (0.5 if gazebo else 1.0)
    landmarks = []
    for _ in range(int(size * size * density)):
        p = rng.uniform(lo + 1, hi - 1)
        if np.linalg.norm(p - clearing[0]) < clearing[1]:
            continue
        z = float(ground(p[None])[0])
        props.tree(b, rng, (p[0], p[1], z), scale=rng.uniform(0.8, 1.8), conifer=bool(rng.random() < 0.3))
        free.mark(p - 0.4, p + 0.4, False)
        landmarks.append([p[0], p[1], z + 1.5])
    for maker, per_m2 in ((props.bush, 1 / 80.0), (props.rock, 1 / 250.0), (props.log, 1 / 400.0)):
        for _ in range(int(size * size * per_m2)):
            p = rng.uniform(lo + 1, hi - 1)
            g = (p[0], p[1], float(ground(p[None])[0]))
            if maker is props.log:
                maker(b, rng, g)
            else:
                maker(b, rng, g, rng.uniform(0.5, 1.5))
            free.mark(p - 0.8, p + 0.8, False)
    mesh = b.build()
    meta = {
        "scene": "forest" + ("+gazebo" if gazebo else ""),
        "size_m": [size, size],
        "trees": len(landmarks),
        "triangles": mesh.num_triangles,
    }
    return Scene(
        kind="forest",
        mesh=mesh,
        free=free.eroded(0.5),
        meta=meta,
        ground=ground,
        landmarks=np.array(landmarks).reshape(-1, 3),
    )


def _gazebo(b: MeshBuilder, rng, c: np.ndarray, r: float, z: float) -> None:
    n = int(rng.integers(6, 9))
    h = rng.uniform(2.4, 3.0)
    b.add_cylinder((c[0], c[1], z + 0.15), r + 0.3, 0.5, resolution=n)  # platform
    for k in range(n):
        a = 2 * np.pi * k / n
        p = c + r * np.array([np.cos(a), np.sin(a)])
        b.add_cylinder((p[0], p[1], z + 0.4 + h / 2), 0.1, h, resolution=8)
        q = c + r * np.array([np.cos(a + 2 * np.pi / n), np.sin(a + 2 * np.pi / n)])
        if k % n != 0:
            b.add_cylinder_between((p[0], p[1], z + 1.3), (q[0], q[1], z + 1.3), 0.04, resolution=6)
    b.add_cone((c[0], c[1], z + 0.4 + h + 0.9), r + 0.8, 1.8, resolution=n)
