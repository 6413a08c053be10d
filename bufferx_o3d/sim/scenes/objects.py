"""Table-top objects (10-50 cm) built from primitives: statuettes, hand tools and mechanical parts."""

from __future__ import annotations

import numpy as np

from ..mesh import MeshBuilder, SceneMesh, rotation_xyz
from .base import Scene

OBJECT_KINDS = ("statuette", "tool", "mechanical_part")


def build_object(rng: np.random.Generator, kind: str | None = None) -> Scene:
    """One object, scaled to a largest extent of 0.1-0.5 m, standing on z = 0, centred on the z axis."""
    if kind is None:
        kind = OBJECT_KINDS[int(rng.integers(0, len(OBJECT_KINDS)))]
    if kind not in OBJECT_KINDS:
        raise ValueError(f"unknown object kind {kind!r}; choose one of: {', '.join(OBJECT_KINDS)}")
    b = MeshBuilder()
    {"statuette": _statuette, "tool": _tool, "mechanical_part": _part}[kind](b, rng)
    mesh = b.build()
    v = mesh.vertices.astype(np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    size = float(rng.uniform(0.1, 0.5))
    scale = size / float((hi - lo).max())
    v = (v - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])) * scale
    mesh = SceneMesh(vertices=v.astype(np.float32), triangles=mesh.triangles)
    meta = {"scene": "object", "object": kind, "size_m": round(size, 4), "triangles": mesh.num_triangles}
    return Scene(kind="object", mesh=mesh, meta=meta, landmarks=np.array([[0.0, 0.0, float(v[:, 2].max()) / 2]]))


def _statuette(b: MeshBuilder, rng) -> None:
    if rng.random() < 0.5:
        b.add_cylinder((0, 0, 0.05), rng.uniform(0.3, 0.5), 0.1, resolution=24)
    else:
        b.add_box((0, 0, 0.05), (rng.uniform(0.6, 0.9), rng.uniform(0.6, 0.9), 0.1))
    z = 0.1
    for _ in range(int(rng.integers(2, 5))):
        h = rng.uniform(0.2, 0.5)
        r = rng.uniform(0.1, 0.3)
        k = rng.random()
        c = (rng.normal(0, 0.03), rng.normal(0, 0.03), z + h / 2)
        if k < 0.4:
            b.add_sphere(c, (r, r * rng.uniform(0.7, 1.0), h / 2), resolution=16)
        elif k < 0.7:
            b.add_cylinder(c, r, h, resolution=20)
        else:
            b.add_cone(c, r, h if rng.random() < 0.5 else -h, resolution=20)
        z += h * 0.9
    b.add_sphere((0, 0, z + 0.1), rng.uniform(0.08, 0.15), resolution=16)
    for side in (-1, 1):
        if rng.random() < 0.7:
            s = np.array([side * 0.15, 0.0, z * rng.uniform(0.5, 0.8)])
            e = s + np.array([side * rng.uniform(0.1, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.2)])
            b.add_cylinder_between(s, e, rng.uniform(0.03, 0.06), resolution=10)
            b.add_sphere(e, 0.05, resolution=10)
    if rng.random() < 0.4:
        b.add_cone((0, 0, z + 0.28), 0.12, 0.2, resolution=16)


def _tool(b: MeshBuilder, rng) -> None:
    L = rng.uniform(0.6, 1.0)
    r = rng.uniform(0.04, 0.07)
    lying = rotation_xyz(0, np.pi / 2, 0)  # tools lie on the table along x
    b.add_cylinder((0, 0, r), r, L * 0.55, rotation=lying, resolution=14)
    b.add_cylinder((L * 0.3, 0, r), r * 0.35, L * 0.25, rotation=lying, resolution=10)
    kind = rng.random()
    head = L * 0.45
    if kind < 0.4:  # hammer
        b.add_box((head, 0, r), (0.12, rng.uniform(0.25, 0.4), 0.12))
    elif kind < 0.7:  # wrench: a flat bar with open jaws
        b.add_box((head, 0, 0.02), (0.1, 0.22, 0.04))
        for s in (-1, 1):
            b.add_box((head + 0.07, s * 0.07, 0.02), (0.08, 0.05, 0.04))
    else:  # screwdriver / chisel tip
        b.add_box((head, 0, r), (0.08, 0.05, 0.012))
    for k in range(5):  # grip ridges
        b.add_cylinder((-L * 0.2 + k * 0.06, 0, r), r * 1.08, 0.015, rotation=lying, resolution=14)


def _part(b: MeshBuilder, rng) -> None:
    W, D, T = rng.uniform(0.6, 1.0), rng.uniform(0.4, 0.8), rng.uniform(0.06, 0.12)
    b.add_box((0, 0, T / 2), (W, D, T))
    for _ in range(int(rng.integers(1, 4))):  # bosses with a raised collar
        c = rng.uniform([-W / 3, -D / 3], [W / 3, D / 3])
        r, h = rng.uniform(0.06, 0.15), rng.uniform(0.1, 0.35)
        b.add_cylinder((c[0], c[1], T + h / 2), r, h, resolution=24)
        b.add_cylinder((c[0], c[1], T + h + 0.01), r * 0.5, 0.02, resolution=16)
    for _ in range(int(rng.integers(1, 4))):  # ribs
        a = rng.uniform(0, np.pi)
        b.add_box(
            (rng.uniform(-W / 3, W / 3), rng.uniform(-D / 3, D / 3), T + 0.06),
            (rng.uniform(0.2, 0.5), 0.03, 0.12),
            yaw=a,
        )
    if rng.random() < 0.6:  # flange: bolts around a circle
        rr = min(W, D) * 0.35
        for k in range(int(rng.integers(4, 9))):
            a = 2 * np.pi * k / 8
            b.add_cylinder((rr * np.cos(a), rr * np.sin(a), T + 0.02), 0.025, 0.04, resolution=6)
    for sx in (-1, 1):  # mounting lugs
        b.add_box((sx * (W / 2 + 0.05), 0, T / 4), (0.1, D * 0.4, T / 2))
