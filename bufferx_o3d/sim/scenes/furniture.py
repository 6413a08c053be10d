"""Procedural furniture and clutter, each built in a local frame.

Local frame: origin at the centre of the footprint on the floor, z up, the front facing +y (so the back
stands against a wall at -y). Every piece reports its footprint and the flat surfaces (height and
half-extents) on which clutter can be put.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..mesh import MeshBuilder, rotation_xyz


@dataclass
class Piece:
    """One piece of furniture in its local frame."""

    name: str
    geometry: MeshBuilder
    width: float  # x extent
    depth: float  # y extent
    height: float
    surfaces: list[tuple[float, float, float]] = field(default_factory=list)  # (z, half_x, half_y)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _legs(b: MeshBuilder, rng, w: float, d: float, h: float, inset: float, round_legs: bool) -> None:
    t = _u(rng, 0.03, 0.06)
    for sx in (-1, 1):
        for sy in (-1, 1):
            c = (sx * (w / 2 - inset), sy * (d / 2 - inset), h / 2)
            if round_legs:
                b.add_cylinder(c, t / 2, h, resolution=8)
            else:
                b.add_box(c, (t, t, h))


def table(rng: np.random.Generator, max_width: float = 1.9, max_depth: float = 1.0) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 0.8, max(0.81, max_width)), _u(rng, 0.6, max(0.61, max_depth)), _u(rng, 0.70, 0.78)
    top = _u(rng, 0.02, 0.05)
    b.add_box((0, 0, h - top / 2), (w, d, top))
    if rng.random() < 0.2:  # pedestal table
        b.add_cylinder((0, 0, (h - top) / 2), _u(rng, 0.04, 0.08), h - top)
        b.add_cylinder((0, 0, 0.015), _u(rng, 0.2, 0.3), 0.03, resolution=20)
    else:
        _legs(b, rng, w, d, h - top, _u(rng, 0.03, 0.1), rng.random() < 0.4)
        if rng.random() < 0.6:  # apron
            a = _u(rng, 0.06, 0.12)
            b.add_box((0, d / 2 - 0.06, h - top - a / 2), (w - 0.12, 0.02, a))
            b.add_box((0, -d / 2 + 0.06, h - top - a / 2), (w - 0.12, 0.02, a))
    return Piece("table", b, w, d, h, [(h, w / 2 - 0.05, d / 2 - 0.05)])


def desk(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 1.0, 1.8), _u(rng, 0.6, 0.8), _u(rng, 0.72, 0.76)
    b.add_box((0, 0, h - 0.015), (w, d, 0.03))
    dw = _u(rng, 0.35, 0.45)
    side = 1 if rng.random() < 0.5 else -1
    cx = side * (w / 2 - dw / 2)
    b.add_box((cx, 0, (h - 0.03) / 2), (dw, d - 0.04, h - 0.03))
    n_drawers = int(rng.integers(2, 5))
    dh = (h - 0.06) / n_drawers
    for k in range(n_drawers):
        z = 0.02 + dh * (k + 0.5)
        b.add_box((cx, d / 2 - 0.01, z), (dw - 0.03, 0.02, dh - 0.02))
        b.add_box((cx, d / 2 + 0.01, z + dh * 0.25), (0.12, 0.02, 0.015))
    ox = -side * (w / 2 - 0.04)
    b.add_box((ox, 0, (h - 0.03) / 2), (0.03, d - 0.04, h - 0.03))
    b.add_box((-side * 0.1, -d / 2 + 0.03, h / 2), (w - dw - 0.1, 0.02, h * 0.5))
    if rng.random() < 0.8:  # monitor on a stand, keyboard
        mw, mh = _u(rng, 0.45, 0.7), _u(rng, 0.3, 0.42)
        yb = -d / 2 + _u(rng, 0.12, 0.25)
        b.add_box((0, yb, h + 0.01), (0.2, 0.16, 0.02))
        b.add_box((0, yb - 0.03, h + 0.12), (0.04, 0.03, 0.22))
        b.add_box((0, yb + 0.01, h + 0.1 + mh / 2), (mw, 0.03, mh), rotation=rotation_xyz(_u(rng, -0.1, 0.1), 0, 0))
        b.add_box((0, yb + 0.28, h + 0.012), (0.44, 0.14, 0.025))
    return Piece("desk", b, w, d, h, [(h, w / 2 - 0.05, d / 2 - 0.05)])


def chair(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    s, sh = _u(rng, 0.40, 0.5), _u(rng, 0.42, 0.48)
    if rng.random() < 0.4:  # office chair: star base, column, seat, back
        b.add_cylinder((0, 0, sh / 2), 0.025, sh - 0.05)
        for k in range(5):
            a = 2 * np.pi * k / 5
            tip = np.array([0.3 * np.cos(a), 0.3 * np.sin(a), 0.06])
            b.add_cylinder_between((0, 0, 0.08), tip, 0.015)
            b.add_sphere(tip - (0, 0, 0.03), 0.03)
        b.add_box((0, 0, sh), (s + 0.05, s, 0.07))
        b.add_box((0, -s / 2 + 0.04, sh + 0.32), (s, 0.06, 0.5), rotation=rotation_xyz(-0.15, 0, 0))
        w = d = 0.62
    else:
        _legs(b, rng, s, s, sh - 0.02, 0.03, rng.random() < 0.5)
        b.add_box((0, 0, sh - 0.01), (s, s, 0.03))
        bh = _u(rng, 0.35, 0.5)
        b.add_box((0, -s / 2 + 0.015, sh + bh / 2), (s, 0.03, bh))
        for sx in (-1, 1):
            b.add_box((sx * (s / 2 - 0.02), -s / 2 + 0.015, sh + bh / 4), (0.03, 0.035, bh / 2))
        w = d = s
    return Piece("chair", b, w, d, sh + 0.5, [])


def _books(b: MeshBuilder, rng, x0: float, x1: float, y: float, z: float, hmax: float, depth: float) -> None:
    x = x0
    while x < x1 - 0.03:
        if rng.random() < 0.15:
            x += _u(rng, 0.05, 0.2)
            continue
        t = _u(rng, 0.015, 0.06)
        if x + t > x1:
            break
        hb = _u(rng, 0.5, 0.95) * hmax
        db = _u(rng, 0.6, 0.95) * depth
        tilt = _u(rng, -0.15, 0.15) if rng.random() < 0.2 else 0.0
        b.add_box((x + t / 2, y - (depth - db) / 2, z + hb / 2), (t, db, hb), rotation=rotation_xyz(0, tilt, 0))
        x += t + _u(rng, 0.0, 0.005)


def shelf(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 0.6, 1.4), _u(rng, 0.28, 0.42), _u(rng, 1.0, 2.1)
    t = 0.02
    for sx in (-1, 1):
        b.add_box((sx * (w / 2 - t / 2), 0, h / 2), (t, d, h))
    b.add_box((0, -d / 2 + 0.005, h / 2), (w, 0.01, h))
    n = max(2, int(h / _u(rng, 0.3, 0.42)))
    boards = np.linspace(0.06, h - t / 2, n + 1)
    surfaces = []
    for k, z in enumerate(boards):
        b.add_box((0, 0, z), (w - 2 * t, d - 0.01, t))
        if k < n:
            gap = boards[k + 1] - z - t
            if rng.random() < 0.75:
                _books(b, rng, -w / 2 + t, w / 2 - t, 0.0, z + t / 2, gap - 0.02, d - 0.02)
            else:
                surfaces.append((z + t / 2, w / 2 - 0.05, d / 2 - 0.05))
    b.add_box((0, 0, 0.03), (w - 2 * t, d - 0.01, 0.06))
    surfaces.append((h, w / 2 - 0.04, d / 2 - 0.04))
    return Piece("shelf", b, w, d, h, surfaces)


def sofa(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d = _u(rng, 1.5, 2.5), _u(rng, 0.8, 1.0)
    sh, bh, arm = _u(rng, 0.38, 0.46), _u(rng, 0.75, 0.95), _u(rng, 0.1, 0.25)
    b.add_box((0, 0, 0.12), (w, d, 0.16))
    for sx in (-1, 1):
        b.add_box((sx * (w / 2 - arm / 2), 0, _u(rng, 0.28, 0.34)), (arm, d, _u(rng, 0.5, 0.66)))
        for sy in (-1, 1):
            b.add_box((sx * (w / 2 - 0.05), sy * (d / 2 - 0.05), 0.02), (0.04, 0.04, 0.04))
    b.add_box((0, -d / 2 + 0.1, (bh + 0.2) / 2), (w - 2 * arm, 0.2, bh - 0.2))
    n = int(rng.integers(2, 4))
    cw = (w - 2 * arm) / n
    for k in range(n):
        x = -w / 2 + arm + cw * (k + 0.5)
        b.add_box((x, 0.08, sh - 0.06), (cw - 0.015, d - 0.25, 0.16))
        b.add_box((x, -d / 2 + 0.25, sh + 0.22), (cw - 0.03, 0.12, 0.4), rotation=rotation_xyz(-0.2, 0, 0))
    for _ in range(int(rng.integers(0, 3))):  # throw pillows
        x = _u(rng, -w / 2 + arm + 0.2, w / 2 - arm - 0.2)
        b.add_sphere((x, -d / 2 + 0.35, sh + 0.2), (0.2, 0.07, 0.18))
    return Piece("sofa", b, w, d, bh, [])


def bed(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d = float(rng.choice([0.9, 1.2, 1.4, 1.6, 1.8])), _u(rng, 1.95, 2.15)
    fh = _u(rng, 0.2, 0.35)
    b.add_box((0, 0, fh / 2), (w + 0.06, d + 0.06, fh))
    mh = _u(rng, 0.18, 0.28)
    b.add_box((0, 0.02, fh + mh / 2), (w, d - 0.04, mh))
    hb = _u(rng, 0.7, 1.2)
    b.add_box((0, -d / 2 - 0.01, hb / 2), (w + 0.1, 0.06, hb))
    top = fh + mh
    for k in range(1 if w < 1.3 else 2):
        x = 0.0 if w < 1.3 else (k - 0.5) * w / 2
        b.add_sphere((x, -d / 2 + 0.3, top + 0.06), (min(0.3, w / 4.5), 0.18, 0.07))
    b.add_box((0, _u(rng, 0.1, 0.3), top + 0.02), (w + 0.08, d * _u(rng, 0.5, 0.7), 0.04))
    return Piece("bed", b, w + 0.1, d + 0.1, hb, [])


def cabinet(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 0.4, 1.6), _u(rng, 0.35, 0.6), _u(rng, 0.5, 1.3)
    b.add_box((0, 0, h / 2 + 0.04), (w, d, h - 0.08))
    b.add_box((0, 0.0, 0.02), (w - 0.04, d - 0.04, 0.04))
    cols = max(1, int(w / _u(rng, 0.35, 0.6)))
    rows = int(rng.integers(1, 5))
    cw, rh = w / cols, (h - 0.1) / rows
    for i in range(cols):
        for j in range(rows):
            x, z = -w / 2 + cw * (i + 0.5), 0.06 + rh * (j + 0.5)
            b.add_box((x, d / 2 + 0.008, z), (cw - 0.01, 0.016, rh - 0.01))
            b.add_box((x, d / 2 + 0.025, z + rh * 0.3), (min(0.12, cw * 0.4), 0.02, 0.02))
    return Piece("cabinet", b, w, d + 0.04, h, [(h, w / 2 - 0.03, d / 2 - 0.03)])


def wardrobe(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 0.8, 2.0), _u(rng, 0.55, 0.65), _u(rng, 1.8, 2.3)
    b.add_box((0, 0, h / 2), (w, d, h))
    n = int(rng.integers(2, 4))
    for k in range(n):
        x = -w / 2 + w / n * (k + 0.5)
        b.add_box((x, d / 2 + 0.008, h / 2), (w / n - 0.008, 0.016, h - 0.05))
        b.add_box((x + (0.3 if k % 2 else -0.3) * w / n, d / 2 + 0.03, h * 0.5), (0.02, 0.02, 0.25))
    return Piece("wardrobe", b, w, d + 0.04, h, [])


def kitchen_counter(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 1.5, 3.5), 0.6, 0.9
    b.add_box((0, -0.02, 0.44), (w, d - 0.04, 0.76))
    b.add_box((0, 0.0, 0.05), (w, d - 0.1, 0.1))
    b.add_box((0, 0.01, h - 0.02), (w + 0.02, d + 0.02, 0.04))
    n = max(2, int(w / 0.6))
    for k in range(n):
        x = -w / 2 + w / n * (k + 0.5)
        b.add_box((x, d / 2 - 0.03, 0.5), (w / n - 0.01, 0.02, 0.7))
        b.add_box((x, d / 2 - 0.01, 0.78), (0.15, 0.02, 0.02))
    if rng.random() < 0.7:  # sink bowl: a raised rim and a tap
        x = _u(rng, -w / 2 + 0.4, w / 2 - 0.4)
        b.add_box((x, 0.0, h + 0.005), (0.5, 0.4, 0.01))
        b.add_cylinder_between((x, -0.22, h), (x, -0.22, h + 0.3), 0.015)
        b.add_cylinder_between((x, -0.22, h + 0.3), (x, -0.05, h + 0.3), 0.012)
    if rng.random() < 0.8:  # upper cabinets
        uh = _u(rng, 0.6, 0.8)
        b.add_box((0, -d / 2 + 0.18, 1.5 + uh / 2), (w, 0.35, uh))
        for k in range(n):
            b.add_box((-w / 2 + w / n * (k + 0.5), -d / 2 + 0.365, 1.5 + uh / 2), (w / n - 0.01, 0.016, uh - 0.02))
    return Piece("kitchen_counter", b, w, d + 0.02, h, [(h, w / 2 - 0.05, d / 2 - 0.08)])


def fridge(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 0.55, 0.8), _u(rng, 0.6, 0.72), _u(rng, 1.4, 1.9)
    b.add_box((0, 0, h / 2), (w, d, h))
    split = h * _u(rng, 0.3, 0.4)
    b.add_box((0, d / 2 + 0.01, split / 2), (w - 0.01, 0.02, split - 0.01))
    b.add_box((0, d / 2 + 0.01, (h + split) / 2), (w - 0.01, 0.02, h - split - 0.01))
    b.add_box((w / 2 - 0.06, d / 2 + 0.04, split + 0.3), (0.025, 0.03, 0.4))
    return Piece("fridge", b, w, d + 0.05, h, [(h, w / 2 - 0.03, d / 2 - 0.03)])


def tv_stand(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d, h = _u(rng, 1.0, 2.0), _u(rng, 0.35, 0.5), _u(rng, 0.4, 0.6)
    b.add_box((0, 0, h / 2), (w, d, h))
    b.add_box((0, d / 2 - 0.1, h / 2), (w - 0.1, 0.2, h - 0.1))
    tw = _u(rng, 0.8, min(1.6, w))
    th = tw * 0.58
    b.add_box((0, -0.05, h + 0.01), (0.3, 0.2, 0.02))
    b.add_box((0, -0.08, h + 0.08), (0.06, 0.03, 0.14))
    b.add_box((0, -0.06, h + 0.1 + th / 2), (tw, 0.04, th))
    return Piece("tv_stand", b, w, d, h + th, [(h, w / 2 - 0.05, d / 2 - 0.05)])


def lamp(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    h = _u(rng, 1.2, 1.8)
    b.add_cylinder((0, 0, 0.015), _u(rng, 0.12, 0.18), 0.03, resolution=16)
    b.add_cylinder((0, 0, h / 2), 0.012, h, resolution=8)
    b.add_cone((0, 0, h), _u(rng, 0.15, 0.25), -_u(rng, 0.2, 0.3), resolution=16)
    return Piece("lamp", b, 0.4, 0.4, h + 0.2, [])


def plant(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    r, ph = _u(rng, 0.1, 0.25), _u(rng, 0.2, 0.45)
    b.add_cylinder((0, 0, ph / 2), r, ph, resolution=16)
    for _ in range(int(rng.integers(4, 10))):
        c = np.array([_u(rng, -r, r), _u(rng, -r, r), ph + _u(rng, 0.1, 0.7)])
        b.add_cylinder_between((0, 0, ph), c, 0.008, resolution=6)
        b.add_sphere(c, (_u(rng, 0.08, 0.2), _u(rng, 0.08, 0.2), _u(rng, 0.05, 0.15)), resolution=6)
    return Piece("plant", b, 2 * r + 0.3, 2 * r + 0.3, ph + 0.9, [])


def box_stack(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, d = _u(rng, 0.3, 0.8), _u(rng, 0.3, 0.7)
    z = 0.0
    for _ in range(int(rng.integers(1, 4))):
        h = _u(rng, 0.15, 0.5)
        bw, bd = w * _u(rng, 0.7, 1.0), d * _u(rng, 0.7, 1.0)
        b.add_box((_u(rng, -0.04, 0.04), _u(rng, -0.04, 0.04), z + h / 2), (bw, bd, h), yaw=_u(rng, -0.3, 0.3))
        z += h
        w, d = bw, bd
    return Piece("boxes", b, w + 0.2, d + 0.2, z, [(z, 0.6 * w / 2, 0.6 * d / 2)])


def bin_or_barrel(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    r, h = _u(rng, 0.1, 0.35), _u(rng, 0.25, 0.9)
    b.add_cylinder((0, 0, h / 2), r, h, resolution=20)
    if rng.random() < 0.5:
        b.add_cylinder((0, 0, h + 0.01), r * 1.05, 0.03, resolution=20)
    return Piece("cylinder", b, 2 * r + 0.05, 2 * r + 0.05, h, [])


def radiator(rng: np.random.Generator) -> Piece:
    b = MeshBuilder()
    w, h = _u(rng, 0.6, 1.4), _u(rng, 0.4, 0.7)
    n = int(w / 0.06)
    for k in range(n):
        b.add_box((-w / 2 + 0.06 * (k + 0.5), 0.0, 0.15 + h / 2), (0.03, 0.08, h))
    b.add_cylinder_between((-w / 2, 0, 0.17), (w / 2, 0, 0.17), 0.015)
    b.add_cylinder_between((-w / 2, 0, 0.13 + h), (w / 2, 0, 0.13 + h), 0.015)
    return Piece("radiator", b, w, 0.12, h + 0.15, [])


def clutter_item(b: MeshBuilder, rng: np.random.Generator, center: np.ndarray, scale: float) -> float:
    """One small object (cup, bottle, book, box, ball, bowl, cone) standing at ``center``; returns its height."""
    kind = int(rng.integers(0, 7))
    s = scale * _u(rng, 0.4, 1.6)
    yaw = _u(rng, 0, np.pi)
    cx, cy, cz = center
    if kind == 0:  # box
        sz = np.array([_u(rng, 0.5, 1.5), _u(rng, 0.5, 1.5), _u(rng, 0.3, 1.5)]) * s
        b.add_box((cx, cy, cz + sz[2] / 2), sz, yaw=yaw)
        return float(sz[2])
    if kind == 1:  # cup / can
        r, h = 0.3 * s, _u(rng, 0.6, 1.2) * s
        b.add_cylinder((cx, cy, cz + h / 2), r, h, resolution=12)
        return h
    if kind == 2:  # bottle
        r, h = 0.25 * s, _u(rng, 1.5, 2.5) * s
        b.add_cylinder((cx, cy, cz + h * 0.35), r, h * 0.7, resolution=12)
        b.add_cone((cx, cy, cz + h * 0.8), r, h * 0.2, resolution=12)
        b.add_cylinder((cx, cy, cz + h * 0.95), r * 0.35, h * 0.1, resolution=8)
        return h
    if kind == 3:  # ball
        r = 0.5 * s
        b.add_sphere((cx, cy, cz + r), r, resolution=10)
        return 2 * r
    if kind == 4:  # bowl: an upside-down cone stub
        r = 0.6 * s
        b.add_cone((cx, cy, cz + r * 0.3), r, -0.6 * r, resolution=16)
        return 0.6 * r
    if kind == 5:  # flat book / tray
        sz = np.array([_u(rng, 1.0, 2.0), _u(rng, 0.8, 1.5), _u(rng, 0.1, 0.3)]) * s
        b.add_box((cx, cy, cz + sz[2] / 2), sz, yaw=yaw)
        return float(sz[2])
    h = _u(rng, 0.8, 2.0) * s  # cone / figurine
    b.add_cone((cx, cy, cz + h / 2), 0.35 * s, h, resolution=12)
    return h


def scatter_clutter(
    b: MeshBuilder, rng, surface: tuple[float, float, float], rot: np.ndarray, offset: np.ndarray, density: float
) -> None:
    """Put clutter on a surface (local frame ``surface``) of a piece placed with ``rot`` and ``offset``."""
    z, hx, hy = surface
    if hx <= 0.03 or hy <= 0.03:
        return
    n = int(rng.poisson(density * 4 * hx * hy * 10))
    local = MeshBuilder()
    for _ in range(min(n, 12)):
        c = np.array([_u(rng, -hx, hx), _u(rng, -hy, hy), z])
        clutter_item(local, rng, c, scale=_u(rng, 0.03, 0.12))
    b.add_builder(local, rotation=rot, offset=offset)


WALL_PIECES: dict[str, Callable[[np.random.Generator], Piece]] = {
    "shelf": shelf,
    "sofa": sofa,
    "bed": bed,
    "cabinet": cabinet,
    "wardrobe": wardrobe,
    "desk": desk,
    "kitchen_counter": kitchen_counter,
    "fridge": fridge,
    "tv_stand": tv_stand,
    "radiator": radiator,
}
FREE_PIECES: dict[str, Callable[[np.random.Generator], Piece]] = {
    "table": table,
    "chair": chair,
    "lamp": lamp,
    "plant": plant,
    "boxes": box_stack,
    "cylinder": bin_or_barrel,
}
