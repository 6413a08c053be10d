"""Buildings with facade relief: floor ledges, pilasters, window sills and lintels, balconies, parapets,
shop fronts. Built in a local frame (footprint centred at the origin, ground at z = 0)."""

from __future__ import annotations

import numpy as np

from ..mesh import MeshBuilder


def building(
    rng: np.random.Generator, width: float, depth: float, height: float, ground_floor_shops: bool = False
) -> MeshBuilder:
    """A block building ``width`` x ``depth`` x ``height`` (local frame) whose four facades carry relief."""
    b = MeshBuilder()
    b.add_box((0, 0, height / 2 - 0.5), (width, depth, height + 1.0))  # 1 m below ground for sloped sites
    style = int(rng.integers(0, 3))
    floor_h = rng.uniform(2.9, 3.8)
    bay = rng.uniform(2.4, 4.0)
    for side in range(4):
        along = width if side % 2 == 0 else depth
        off = depth / 2 if side % 2 == 0 else width / 2
        _facade(b, rng, side, along, off, height, floor_h, bay, style, ground_floor_shops)
    par = rng.uniform(0.0, 1.2)
    if par > 0.3:  # parapet around the roof
        t = 0.25
        for side in range(4):
            L = width if side % 2 == 0 else depth
            _box_on_side(b, side, width, depth, -L / 2, L / 2, height, height + par, -t, 0.0)
    for _ in range(int(rng.integers(0, 4))):  # rooftop units
        s = rng.uniform(1.0, 4.0, 3) * np.array([1, 1, 0.6])
        c = (rng.uniform(-0.35, 0.35) * width, rng.uniform(-0.35, 0.35) * depth, height + s[2] / 2)
        b.add_box(c, s)
    return b


def _box_on_side(
    b: MeshBuilder,
    side: int,
    width: float,
    depth: float,
    s0: float,
    s1: float,
    z0: float,
    z1: float,
    d0: float,
    d1: float,
) -> None:
    """A box on facade ``side`` (0: +y, 1: +x, 2: -y, 3: -x) spanning ``s0..s1`` along it, ``z0..z1`` high,
    from ``d0`` to ``d1`` metres outward of the wall plane (negative = inward)."""
    half = depth / 2 if side % 2 == 0 else width / 2
    n0, n1 = half + d0, half + d1
    if side == 0:
        lo, hi = (s0, n0, z0), (s1, n1, z1)
    elif side == 2:
        lo, hi = (-s1, -n1, z0), (-s0, -n0, z1)
    elif side == 1:
        lo, hi = (n0, -s1, z0), (n1, -s0, z1)
    else:
        lo, hi = (-n1, s0, z0), (-n0, s1, z1)
    b.add_box_minmax(lo, hi)


def _facade(
    b: MeshBuilder,
    rng,
    side: int,
    along: float,
    off: float,
    height: float,
    floor_h: float,
    bay: float,
    style: int,
    shops: bool,
) -> None:
    width, depth = (along, 2 * off) if side % 2 == 0 else (2 * off, along)
    n_floors = max(1, int(height / floor_h))
    n_bays = max(1, int(along / bay))
    bw = along / n_bays
    z_start = floor_h if shops else 0.0
    if shops:  # recessed shop fronts with an awning
        _box_on_side(b, side, width, depth, -along / 2, along / 2, floor_h - 0.3, floor_h, 0.0, 0.3)
        for k in range(n_bays + 1):
            s = -along / 2 + k * bw
            _box_on_side(b, side, width, depth, s - 0.2, s + 0.2, 0.0, floor_h, 0.0, 0.25)
        if rng.random() < 0.6:
            _box_on_side(
                b,
                side,
                width,
                depth,
                -along / 2 + 0.5,
                along / 2 - 0.5,
                floor_h - 0.6,
                floor_h - 0.5,
                0.3,
                rng.uniform(1.0, 2.0),
            )
    if style == 0:  # ledges and pilasters: windows recessed between them
        for f in range(n_floors + 1):
            z = f * floor_h
            if z <= z_start or z > height:
                continue
            _box_on_side(b, side, width, depth, -along / 2, along / 2, z - 0.2, z + 0.05, 0.0, rng.uniform(0.1, 0.25))
        for k in range(n_bays + 1):
            s = -along / 2 + k * bw
            _box_on_side(b, side, width, depth, s - 0.2, s + 0.2, z_start, height, 0.0, 0.15)
    else:  # punched windows: sills and lintels, maybe balconies
        ww = bw * rng.uniform(0.4, 0.7)
        balcony = style == 2
        for f in range(n_floors):
            z = f * floor_h
            if z < z_start:
                continue
            for k in range(n_bays):
                s = -along / 2 + (k + 0.5) * bw
                _box_on_side(b, side, width, depth, s - ww / 2 - 0.05, s + ww / 2 + 0.05, z + 0.85, z + 0.93, 0.0, 0.12)
                _box_on_side(b, side, width, depth, s - ww / 2, s + ww / 2, z + 2.3, z + 2.45, 0.0, 0.06)
                if balcony and f > 0 and k % 2 == 0 and rng.random() < 0.7:
                    _box_on_side(b, side, width, depth, s - bw * 0.45, s + bw * 0.45, z - 0.15, z, 0.0, 1.2)
                    _box_on_side(b, side, width, depth, s - bw * 0.45, s + bw * 0.45, z, z + 1.0, 1.15, 1.2)
    if rng.random() < 0.5:  # an entrance: a canopy and steps
        s = rng.uniform(-along / 3, along / 3)
        _box_on_side(b, side, width, depth, s - 1.0, s + 1.0, 2.6, 2.75, 0.0, 1.5)
        _box_on_side(b, side, width, depth, s - 1.2, s + 1.2, 0.0, 0.15, 0.0, 1.0)
