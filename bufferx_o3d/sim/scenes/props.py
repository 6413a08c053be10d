"""Outdoor props built from primitives: vehicles, trees, poles, signs, benches, bins, bushes, rocks, logs,
fences. Each adds itself to a builder at a ground position ``p`` (x, y, z) with a heading ``yaw``."""

from __future__ import annotations

import numpy as np

from ..mesh import MeshBuilder, rotation_xyz, rotation_z


def _at(p, yaw: float, local) -> np.ndarray:
    return np.asarray(p, dtype=np.float64) + rotation_z(yaw) @ np.asarray(local, dtype=np.float64)


def car(b: MeshBuilder, rng: np.random.Generator, p, yaw: float) -> None:
    """A car, van or small truck: body, cabin and four wheels."""
    kind = rng.random()
    if kind < 0.7:
        L, W, hb, hc = rng.uniform(3.8, 4.9), rng.uniform(1.65, 1.9), rng.uniform(0.55, 0.75), rng.uniform(0.45, 0.6)
        cab = (rng.uniform(0.45, 0.6) * L, rng.uniform(-0.05, 0.15) * L)
    elif kind < 0.9:
        L, W, hb, hc = rng.uniform(4.5, 5.5), rng.uniform(1.8, 2.0), rng.uniform(0.9, 1.2), rng.uniform(0.7, 0.9)
        cab = (0.85 * L, -0.05 * L)
    else:
        L, W, hb, hc = rng.uniform(6.0, 9.0), rng.uniform(2.2, 2.5), rng.uniform(1.0, 1.3), rng.uniform(1.2, 1.8)
        cab = (0.75 * L, -0.1 * L)
    R = rotation_z(yaw)
    clear = 0.25
    b.add_box(_at(p, yaw, (0, 0, clear + hb / 2)), (L, W, hb), rotation=R)
    b.add_box(_at(p, yaw, (cab[1], 0, clear + hb + hc / 2)), (cab[0], W * 0.92, hc), rotation=R)
    r = rng.uniform(0.3, 0.4)
    wheel_rot = R @ rotation_xyz(np.pi / 2, 0, 0)
    for sx in (-1, 1):
        for sy in (-1, 1):
            b.add_cylinder(
                _at(p, yaw, (sx * (L / 2 - 0.8), sy * (W / 2 - 0.1), r)), r, 0.22, rotation=wheel_rot, resolution=12
            )
    for sy in (-1, 1):  # mirrors
        b.add_box(
            _at(p, yaw, (cab[1] + cab[0] / 2 - 0.1, sy * (W / 2 + 0.1), clear + hb + 0.1)), (0.1, 0.2, 0.12), rotation=R
        )


def tree(
    b: MeshBuilder, rng: np.random.Generator, p, scale: float = 1.0, conifer: bool | None = None, branches: bool = True
) -> None:
    """A tree: a slightly leaning trunk, a few branches and a crown of blobs (or stacked cones)."""
    if conifer is None:
        conifer = bool(rng.random() < 0.25)
    p = np.asarray(p, dtype=np.float64)
    h = rng.uniform(4.0, 12.0) * scale
    r = rng.uniform(0.08, 0.3) * scale
    lean = rng.normal(0, 0.05, 2)
    top = p + np.array([lean[0] * h, lean[1] * h, h])
    b.add_cylinder_between(p - (0, 0, 0.2), top, r, resolution=10)
    if conifer:
        for k in range(int(rng.integers(3, 6))):
            z = 0.35 + 0.15 * k
            cr = (1.0 - 0.17 * k) * rng.uniform(1.2, 2.2) * scale
            b.add_cone(p + np.array([lean[0] * h * z, lean[1] * h * z, h * z]), cr, h * 0.3, resolution=12)
        return
    base = rng.uniform(0.35, 0.6)
    if branches:
        for _ in range(int(rng.integers(2, 6))):
            z = rng.uniform(base, 0.9)
            a = rng.uniform(0, 2 * np.pi)
            s = p + np.array([lean[0] * h * z, lean[1] * h * z, h * z])
            length = rng.uniform(0.25, 0.5) * h
            e = s + length * np.array([np.cos(a) * 0.8, np.sin(a) * 0.8, rng.uniform(0.3, 0.8)])
            b.add_cylinder_between(s, e, r * rng.uniform(0.3, 0.5), resolution=6)
    crown = rng.uniform(0.25, 0.45) * h
    centre = p + np.array([lean[0] * h, lean[1] * h, h * (base + 1.0) / 2 + crown * 0.3])
    for _ in range(int(rng.integers(4, 9))):
        c = centre + rng.normal(0, 0.45, 3) * crown * np.array([1.0, 1.0, 0.6])
        b.add_sphere(c, rng.uniform(0.45, 0.8, 3) * crown, resolution=7)


def streetlight(b: MeshBuilder, rng: np.random.Generator, p, yaw: float) -> None:
    h = rng.uniform(5.0, 9.0)
    b.add_cylinder(_at(p, yaw, (0, 0, h / 2)), rng.uniform(0.06, 0.12), h, resolution=10)
    arm = rng.uniform(1.0, 2.5)
    end = _at(p, yaw, (arm, 0, h))
    b.add_cylinder_between(_at(p, yaw, (0, 0, h - 0.2)), end, 0.04, resolution=6)
    b.add_box(end - (0, 0, 0.1), (0.6, 0.3, 0.15), yaw=yaw)


def sign(b: MeshBuilder, rng: np.random.Generator, p, yaw: float) -> None:
    h = rng.uniform(2.0, 3.2)
    b.add_cylinder(_at(p, yaw, (0, 0, h / 2)), 0.035, h, resolution=8)
    if rng.random() < 0.5:
        b.add_box(_at(p, yaw, (0, 0, h)), (0.05, rng.uniform(0.5, 0.9), rng.uniform(0.4, 0.9)), yaw=yaw)
    else:
        b.add_cylinder(
            _at(p, yaw, (0, 0, h)),
            rng.uniform(0.3, 0.45),
            0.04,
            rotation=rotation_z(yaw) @ rotation_xyz(0, np.pi / 2, 0),
            resolution=16,
        )


def pole(b: MeshBuilder, rng: np.random.Generator, p) -> None:
    h = rng.uniform(0.8, 12.0)
    b.add_cylinder(np.asarray(p) + (0, 0, h / 2), rng.uniform(0.05, 0.2), h, resolution=10)


def bench(b: MeshBuilder, rng: np.random.Generator, p, yaw: float) -> None:
    L = rng.uniform(1.2, 2.2)
    R = rotation_z(yaw)
    b.add_box(_at(p, yaw, (0, 0, 0.45)), (L, 0.45, 0.05), rotation=R)
    b.add_box(_at(p, yaw, (0, -0.22, 0.7)), (L, 0.05, 0.35), rotation=R @ rotation_xyz(0.15, 0, 0))
    for sx in (-1, 1):
        b.add_box(_at(p, yaw, (sx * (L / 2 - 0.1), 0, 0.22)), (0.06, 0.45, 0.44), rotation=R)


def bin_(b: MeshBuilder, rng: np.random.Generator, p) -> None:
    r, h = rng.uniform(0.2, 0.4), rng.uniform(0.7, 1.2)
    if rng.random() < 0.5:
        b.add_cylinder(np.asarray(p) + (0, 0, h / 2), r, h, resolution=14)
    else:
        b.add_box(np.asarray(p) + (0, 0, h / 2), (2 * r, 2 * r, h), yaw=rng.uniform(0, np.pi))


def bush(b: MeshBuilder, rng: np.random.Generator, p, scale: float = 1.0) -> None:
    for _ in range(int(rng.integers(2, 6))):
        c = np.asarray(p) + np.array([*rng.normal(0, 0.4 * scale, 2), rng.uniform(0.2, 0.6) * scale])
        b.add_sphere(c, rng.uniform(0.3, 0.9, 3) * scale, resolution=6)


def rock(b: MeshBuilder, rng: np.random.Generator, p, scale: float = 1.0) -> None:
    s = rng.uniform(0.2, 1.2, 3) * scale
    b.add_primitive(
        "sphere",
        np.asarray(p) + (0, 0, s[2] * 0.25),
        s,
        rotation_xyz(*rng.uniform(-0.4, 0.4, 2), rng.uniform(0, np.pi)),
        resolution=5,
    )


def log(b: MeshBuilder, rng: np.random.Generator, p) -> None:
    a = rng.uniform(0, np.pi)
    L, r = rng.uniform(2.0, 7.0), rng.uniform(0.1, 0.35)
    d = np.array([np.cos(a), np.sin(a), rng.uniform(-0.05, 0.05)]) * L / 2
    c = np.asarray(p) + (0, 0, r * 0.8)
    b.add_cylinder_between(c - d, c + d, r, resolution=10)


def fence(b: MeshBuilder, rng: np.random.Generator, a, c, height: float | None = None) -> None:
    """A fence of posts and two rails from ``a`` to ``c`` (ground points)."""
    a, c = np.asarray(a, dtype=np.float64), np.asarray(c, dtype=np.float64)
    h = rng.uniform(0.8, 2.0) if height is None else height
    n = max(2, int(np.linalg.norm(c - a) / rng.uniform(1.5, 3.0)) + 1)
    for s in np.linspace(0, 1, n):
        q = a + (c - a) * s
        b.add_box(q + (0, 0, h / 2), (0.08, 0.08, h))
    for z in (0.3 * h, 0.9 * h):
        b.add_cylinder_between(a + (0, 0, z), c + (0, 0, z), 0.025, resolution=6)


def bus_stop(b: MeshBuilder, rng: np.random.Generator, p, yaw: float) -> None:
    L, D, H = rng.uniform(3.0, 5.0), 1.5, 2.5
    R = rotation_z(yaw)
    b.add_box(_at(p, yaw, (0, 0, H)), (L, D, 0.08), rotation=R)
    b.add_box(_at(p, yaw, (0, -D / 2, H / 2)), (L, 0.03, H - 0.3), rotation=R)
    for sx in (-1, 1):
        b.add_box(_at(p, yaw, (sx * L / 2, 0, H / 2)), (0.03, D, H - 0.3), rotation=R)
    bench(b, rng, _at(p, yaw, (0, -0.3, 0)), yaw)
