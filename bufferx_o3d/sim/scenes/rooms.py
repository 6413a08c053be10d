"""Rooms and apartments: walls with doors, windows and trim, floor and ceiling, furnished by room type.

The floor plan is the rectangle [0, W] x [0, D] (z up, floor at 0); an apartment splits it into two to
four rooms by interior walls with doorways. Walls are thick boxes, so both faces of an interior wall
show; windows are holes with frames (glass is invisible to depth sensors, as in real data).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..mesh import MeshBuilder, rotation_z
from .base import FreeSpace, Scene
from .furniture import FREE_PIECES, WALL_PIECES, Piece, clutter_item, scatter_clutter

ROOM_TYPES = {
    "bedroom": (["bed", "wardrobe", "cabinet", "desk", "shelf", "radiator"], ["chair", "lamp", "plant", "boxes"]),
    "office": (
        ["desk", "desk", "shelf", "cabinet", "shelf", "radiator"],
        ["chair", "chair", "table", "plant", "boxes", "cylinder"],
    ),
    "kitchen": (["kitchen_counter", "fridge", "cabinet", "shelf"], ["table", "chair", "chair", "cylinder", "plant"]),
    "living": (["sofa", "tv_stand", "shelf", "cabinet", "radiator"], ["table", "lamp", "plant", "chair", "cylinder"]),
    "storage": (["shelf", "shelf", "cabinet", "wardrobe"], ["boxes", "boxes", "cylinder", "table"]),
}


@dataclass
class Wall:
    """An axis-aligned wall: along x (axis 0) or y (axis 1), between coordinates a and b, at ``pos``."""

    axis: int
    pos: float
    a: float
    b: float
    thickness: float
    side: int  # +1/-1: which side of ``pos`` the solid lies on; 0: centred (interior wall)
    openings: list[tuple[float, float, float, float, str]] = field(default_factory=list)  # s0, s1, z0, z1, kind

    def faces(self) -> list[int]:
        """Normals (+1/-1 along the perpendicular axis) of the faces that look into rooms."""
        return [-self.side] if self.side else [1, -1]

    def face_coord(self, normal: int) -> float:
        if self.side:
            return self.pos
        return self.pos + normal * self.thickness / 2

    def slab(self, s0: float, s1: float, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
        if self.side:
            p0, p1 = sorted((self.pos, self.pos + self.side * self.thickness))
        else:
            p0, p1 = self.pos - self.thickness / 2, self.pos + self.thickness / 2
        lo, hi = np.zeros(3), np.zeros(3)
        lo[self.axis], hi[self.axis] = s0, s1
        lo[1 - self.axis], hi[1 - self.axis] = p0, p1
        lo[2], hi[2] = z0, z1
        return lo, hi

    def point(self, s: float, normal: int, offset: float, z: float) -> np.ndarray:
        p = np.zeros(3)
        p[self.axis] = s
        p[1 - self.axis] = self.face_coord(normal) + normal * offset
        p[2] = z
        return p


@dataclass
class Layout:
    builder: MeshBuilder
    blocked: list[tuple[np.ndarray, np.ndarray]]  # xy rectangles (lo, hi)
    landmarks: list[np.ndarray] = field(default_factory=list)  # centres of furniture, for cameras to look at
    fixtures: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # blocked even in doorways
    _stack: tuple[np.ndarray, np.ndarray] | None = None

    def fits(self, lo: np.ndarray, hi: np.ndarray, margin: float = 0.03) -> bool:
        """True if the xy rectangle ``lo``-``hi`` keeps ``margin`` from every blocked rectangle."""
        if not self.blocked:
            return True
        if self._stack is None or len(self._stack[0]) != len(self.blocked):  # rectangles are only appended
            self._stack = (np.array([b[0][:2] for b in self.blocked]), np.array([b[1][:2] for b in self.blocked]))
        blo, bhi = self._stack
        hit = (np.asarray(lo)[:2] < bhi + margin).all(axis=1) & (np.asarray(hi)[:2] > blo - margin).all(axis=1)
        return not bool(hit.any())


def build_room(rng: np.random.Generator, apartment: bool | None = None) -> Scene:
    """A furnished room (or an apartment of 2-4 rooms when ``apartment``; random when None)."""
    if apartment is None:
        apartment = bool(rng.random() < 0.35)
    if apartment:
        W, D = rng.uniform(6.0, 11.0), rng.uniform(5.0, 8.0)
    else:
        W, D = rng.uniform(2.8, 7.5), rng.uniform(2.6, 6.0)
    H = rng.uniform(2.4, 3.1)
    t_out = rng.uniform(0.15, 0.3)
    walls = [
        Wall(0, 0.0, -t_out, W + t_out, t_out, -1),
        Wall(0, D, -t_out, W + t_out, t_out, +1),
        Wall(1, 0.0, 0.0, D, t_out, -1),
        Wall(1, W, 0.0, D, t_out, +1),
    ]
    cells = [(np.array([0.0, 0.0]), np.array([W, D]))]
    if apartment:
        cells = _split(rng, walls, cells, W, D)
    add_outer_openings(rng, walls, H)
    lay = Layout(MeshBuilder(), [])
    b = lay.builder
    b.add_box_minmax((-t_out, -t_out, -0.1), (W + t_out, D + t_out, 0.0))
    b.add_box_minmax((-t_out, -t_out, H), (W + t_out, D + t_out, H + 0.1))
    for w in walls:
        build_wall(rng, lay, w, H)
    ceiling_details(rng, b, cells, H)
    doorways = doorway_zones(walls)
    lay.blocked += doorways
    types = list(ROOM_TYPES)
    room_types = []
    for lo, hi in cells:
        rt = types[int(rng.integers(0, len(types)))]
        room_types.append(rt)
        furnish(rng, lay, walls, lo, hi, ROOM_TYPES[rt])
    free = plan_free_space(np.array([-t_out, -t_out]), np.array([W + t_out, D + t_out]), lay, walls, doorways)
    mesh = b.build()
    meta = {
        "scene": "apartment" if apartment else "room",
        "size_m": [round(W, 3), round(D, 3), round(H, 3)],
        "rooms": room_types,
        "triangles": mesh.num_triangles,
    }
    return Scene(
        kind="room", mesh=mesh, free=free.eroded(0.3), meta=meta, landmarks=np.array(lay.landmarks).reshape(-1, 3)
    )


def plan_free_space(
    lo: np.ndarray, hi: np.ndarray, lay: Layout, walls: list[Wall], doorways: list[tuple[np.ndarray, np.ndarray]]
) -> FreeSpace:
    """Where people can stand: inside the plan, off walls and furniture, and through every doorway."""
    free = FreeSpace.empty(lo, hi)
    inner = [w for w in walls if w.side]
    free.mark(lo + max(w.thickness for w in inner), hi - max(w.thickness for w in inner), True)
    for blo, bhi in lay.blocked:
        free.mark(blo[:2], bhi[:2], False)
    for blo, bhi in doorways:
        free.mark(blo[:2], bhi[:2], True)
    for w in walls:
        for s0, s1, _, _, kind in w.openings:
            if kind in ("door", "opening") and not w.side:
                blo, bhi = w.slab(s0, s1, 0.0, 0.0)
                free.mark(blo[:2], bhi[:2], True)
    for blo, bhi in lay.fixtures:
        free.mark(blo[:2], bhi[:2], False)
    return free


def doorway_zones(walls: list[Wall]) -> list[tuple[np.ndarray, np.ndarray]]:
    """A 0.9 m deep rectangle in front of every doorway, kept clear of furniture."""
    zones = []
    for w in walls:
        for s0, s1, _, _, kind in w.openings:
            if kind in ("door", "opening"):
                for n in w.faces():
                    p, q = w.point(s0, n, 0.0, 0.0), w.point(s1, n, 0.9, 0.0)
                    zones.append((np.minimum(p, q), np.maximum(p, q)))
    return zones


def _split(rng, walls: list[Wall], cells, W: float, D: float):
    """Split the plan by one wall across x, then maybe one half across y; doorways in each new wall."""
    t = rng.uniform(0.1, 0.15)
    x = rng.uniform(0.4, 0.6) * W
    walls.append(Wall(1, x, 0.0, D, t, 0, [door_opening(rng, 0.0, D)]))
    left, right = (np.array([0.0, 0.0]), np.array([x, D])), (np.array([x, 0.0]), np.array([W, D]))
    out = [left, right]
    if rng.random() < 0.7:
        lo, hi = out.pop(int(rng.integers(0, 2)))
        y = rng.uniform(0.4, 0.6) * D
        walls.append(Wall(0, y, lo[0], hi[0], t, 0, [door_opening(rng, lo[0], hi[0])]))
        out += [(lo, np.array([hi[0], y])), (np.array([lo[0], y]), hi)]
    return out


def door_opening(rng, a: float, b: float) -> tuple[float, float, float, float, str]:
    w = rng.uniform(0.8, 1.0)
    s0 = rng.uniform(a + 0.3, max(a + 0.31, b - 0.3 - w))
    return (s0, s0 + w, 0.0, rng.uniform(2.0, 2.15), "door")


def add_outer_openings(rng, walls: list[Wall], H: float) -> None:
    for w in walls[:4]:
        length = w.b - w.a
        s = w.a + 0.4 + w.thickness
        end = w.b - 0.4 - w.thickness
        while s < end - 0.6:
            r = rng.random()
            if r < 0.35:
                ww = rng.uniform(0.6, 2.0)
                if s + ww > end:
                    break
                z0 = rng.uniform(0.6, 1.0)
                w.openings.append((s, s + ww, z0, min(H - 0.2, z0 + rng.uniform(1.0, 1.6)), "window"))
                s += ww + rng.uniform(0.4, 1.5)
            elif r < 0.45 and not any(o[4] == "door" for o in w.openings):
                d = door_opening(rng, s - 0.3, min(end, s + 1.4))
                w.openings.append(d)
                s = d[1] + rng.uniform(0.4, 1.0)
            else:
                s += rng.uniform(0.5, 0.25 * length + 0.5)


def build_wall(rng, lay: Layout, w: Wall, H: float) -> None:
    b = lay.builder
    ops = sorted(w.openings)
    s = w.a
    for s0, s1, z0, z1, kind in ops:
        if s0 > s:
            b.add_box_minmax(*w.slab(s, s0, 0.0, H))
        if z0 > 0:
            b.add_box_minmax(*w.slab(s0, s1, 0.0, z0))
        b.add_box_minmax(*w.slab(s0, s1, z1, H))
        s = s1
        _opening_trim(rng, lay, w, s0, s1, z0, z1, kind)
    if s < w.b:
        b.add_box_minmax(*w.slab(s, w.b, 0.0, H))
    lo, hi = w.slab(w.a, w.b, 0.0, H)
    lay.blocked.append((lo, hi))
    bh, bt = rng.uniform(0.05, 0.12), rng.uniform(0.01, 0.02)
    for n in w.faces():
        cuts = [(o[0], o[1]) for o in ops if o[4] in ("door", "opening")]
        s = w.a
        for c0, c1 in cuts + [(w.b, w.b)]:
            if c0 - s > 0.05:
                _face_box(b, w, n, s, c0, 0.0, bh, bt)
            s = c1
        _wall_items(rng, lay, w, n, ops, H)


def _face_box(b: MeshBuilder, w: Wall, n: int, s0: float, s1: float, z0: float, z1: float, depth: float) -> None:
    p = w.point(s0, n, 0.0, z0)
    q = w.point(s1, n, depth, z1)
    b.add_box_minmax(np.minimum(p, q), np.maximum(p, q))


def _opening_trim(rng, lay: Layout, w: Wall, s0, s1, z0, z1, kind: str) -> None:
    b = lay.builder
    c = rng.uniform(0.04, 0.08)
    for n in [-w.side] if w.side else [1, -1]:
        if kind in ("door", "opening"):
            _face_box(b, w, n, s0 - c, s0, 0.0, z1 + c, 0.015)
            _face_box(b, w, n, s1, s1 + c, 0.0, z1 + c, 0.015)
            _face_box(b, w, n, s0 - c, s1 + c, z1, z1 + c, 0.015)
        else:
            _face_box(b, w, n, s0 - 0.03, s1 + 0.03, z0 - 0.03, z0, rng.uniform(0.03, 0.06))  # sill
    if kind == "opening":  # a wide passage: casing only
        return
    if kind == "window":
        slo, shi = w.slab(s0, s1, z0, z1)
        mid = (slo[1 - w.axis] + shi[1 - w.axis]) / 2
        fw = 0.05
        for s in np.linspace(s0, s1, int(rng.integers(2, 4))):
            lo, hi = np.zeros(3), np.zeros(3)
            lo[w.axis], hi[w.axis] = s - fw / 2, s + fw / 2
            lo[1 - w.axis], hi[1 - w.axis] = mid - 0.03, mid + 0.03
            lo[2], hi[2] = z0, z1
            b.add_box_minmax(lo, hi)
        for z in (z0 + fw / 2, z1 - fw / 2, (z0 + z1) / 2) if rng.random() < 0.5 else (z0 + fw / 2, z1 - fw / 2):
            lo, hi = np.zeros(3), np.zeros(3)
            lo[w.axis], hi[w.axis] = s0, s1
            lo[1 - w.axis], hi[1 - w.axis] = mid - 0.03, mid + 0.03
            lo[2], hi[2] = z - fw / 2, z + fw / 2
            b.add_box_minmax(lo, hi)
    else:
        if w.side:  # an entrance door: closed leaf in the opening
            lo, hi = w.slab(s0, s1, 0.0, z1)
            depth_axis = 1 - w.axis
            mid = (lo[depth_axis] + hi[depth_axis]) / 2
            lo[depth_axis], hi[depth_axis] = mid - 0.02, mid + 0.02
            b.add_box_minmax(lo, hi)
        else:  # interior door: the leaf stands open at a random angle
            ang = rng.uniform(1.2, 1.75)  # opened 70-100 degrees
            n = 1 if rng.random() < 0.5 else -1
            hinge = w.point(s0, n, 0.0, 0.0)
            width = s1 - s0
            u = np.zeros(3)
            u[w.axis] = np.cos(ang)
            u[1 - w.axis] = n * np.sin(ang)
            centre = hinge + u * width / 2 + np.array([0, 0, z1 / 2 - 0.005])
            yaw = float(np.arctan2(u[1], u[0]))
            b.add_box(centre, (width, 0.04, z1 - 0.01), yaw=yaw)
            tip = hinge + u * width
            lay.fixtures.append((np.minimum(hinge, tip) - 0.05, np.maximum(hinge, tip) + 0.05))
            lay.blocked.append(lay.fixtures[-1])
            b.add_sphere(hinge + u * (width - 0.07) + np.array([0, 0, 1.0]) + np.cross([0, 0, 1], u) * 0.05, 0.03)


def _wall_items(rng, lay: Layout, w: Wall, n: int, ops, H: float) -> None:
    """Pictures, whiteboards, switches, outlets, wall shelves, pilasters and air conditioners on one face;
    the deeper ones are kept clear of (blocked for) people walking by."""
    b = lay.builder
    length = w.b - w.a

    def clear(s0: float, s1: float, z0: float, z1: float) -> bool:
        return all(s1 < o[0] - 0.1 or s0 > o[1] + 0.1 or z1 < o[2] or z0 > o[3] for o in ops)

    for _ in range(int(rng.poisson(0.6 * length))):
        kind = rng.random()
        if kind < 0.35:
            ww, hh = rng.uniform(0.25, 1.3), rng.uniform(0.2, 0.9)
            z = rng.uniform(1.1, min(2.0, H - 0.3 - hh / 2))
            depth = rng.uniform(0.01, 0.04)
        elif kind < 0.5:
            ww, hh, z, depth = rng.uniform(1.0, 2.0), rng.uniform(0.8, 1.2), rng.uniform(1.3, 1.6), 0.02
        elif kind < 0.75:
            ww, hh, z, depth = rng.uniform(0.07, 0.1), rng.uniform(0.07, 0.12), rng.choice([0.3, 1.1]), 0.012
        elif kind < 0.88:
            ww, hh, z, depth = rng.uniform(0.5, 1.2), 0.025, rng.uniform(1.2, 1.9), rng.uniform(0.15, 0.3)
        elif kind < 0.95:
            ww, hh, z, depth = rng.uniform(0.25, 0.5), H, H / 2, rng.uniform(0.1, 0.35)
        else:
            ww, hh, z, depth = rng.uniform(0.7, 1.0), 0.3, H - 0.35, 0.22
        s = rng.uniform(w.a + ww / 2 + 0.05, max(w.a + ww / 2 + 0.06, w.b - ww / 2 - 0.05))
        if not clear(s - ww / 2, s + ww / 2, z - hh / 2, z + hh / 2):
            continue
        _face_box(b, w, n, s - ww / 2, s + ww / 2, z - hh / 2, z + hh / 2, depth)
        if depth > 0.05:
            p, q = w.point(s - ww / 2, n, 0.0, 0.0), w.point(s + ww / 2, n, depth, 0.0)
            lay.blocked.append((np.minimum(p, q), np.maximum(p, q)))
        if 0.75 <= kind < 0.88:  # wall shelf: brackets and a few items
            for e in (-1, 1):
                _face_box(b, w, n, s + e * ww / 3 - 0.01, s + e * ww / 3 + 0.01, z - 0.15, z, depth * 0.8)
            for _ in range(int(rng.integers(0, 4))):
                p = w.point(rng.uniform(s - ww / 2 + 0.05, s + ww / 2 - 0.05), n, depth / 2, z + 0.0125)
                clutter_item(b, rng, p, rng.uniform(0.03, 0.08))


def ceiling_details(rng, b: MeshBuilder, cells, H: float) -> None:
    for lo, hi in cells:
        area = float(np.prod(hi - lo))
        for _ in range(int(rng.integers(1, 2 + area // 6))):
            c = lo + (hi - lo) * rng.uniform(0.2, 0.8, 2)
            if rng.random() < 0.6:
                s = rng.uniform(0.3, 1.2, 2)
                b.add_box((c[0], c[1], H - 0.02), (s[0], s[1], 0.04))
            else:
                drop = rng.uniform(0.3, 0.8)
                b.add_cylinder((c[0], c[1], H - drop / 2), 0.006, drop, resolution=6)
                b.add_cone((c[0], c[1], H - drop - 0.08), rng.uniform(0.12, 0.3), 0.16, resolution=16)
        if rng.random() < 0.25:  # a beam or soffit across the room
            z = H - rng.uniform(0.15, 0.4)
            if rng.random() < 0.5:
                y = rng.uniform(lo[1] + 0.5, hi[1] - 0.5)
                b.add_box_minmax((lo[0], y - 0.15, z), (hi[0], y + 0.15, H))
            else:
                x = rng.uniform(lo[0] + 0.5, hi[0] - 0.5)
                b.add_box_minmax((x - 0.15, lo[1], z), (x + 0.15, hi[1], H))


def place_piece(rng, lay: Layout, piece: Piece, centre: np.ndarray, yaw: float, density: float) -> bool:
    rot = rotation_z(yaw)
    corners = np.array([[sx * piece.width / 2, sy * piece.depth / 2, 0] for sx in (-1, 1) for sy in (-1, 1)]) @ rot.T
    lo, hi = corners.min(axis=0) + centre, corners.max(axis=0) + centre
    if not lay.fits(lo, hi):
        return False
    lay.builder.add_builder(piece.geometry, rotation=rot, offset=centre)
    for surf in piece.surfaces:
        if rng.random() < 0.8:
            scatter_clutter(lay.builder, rng, surf, rot, centre, density)
    lay.blocked.append((lo, hi))
    lay.landmarks.append(centre + np.array([0.0, 0.0, float(np.clip(piece.height / 2, 0.3, 1.4))]))
    return True


def furnish(
    rng,
    lay: Layout,
    walls: list[Wall],
    lo: np.ndarray,
    hi: np.ndarray,
    kinds: tuple[list[str], list[str]],
    density_scale: float = 1.0,
) -> None:
    """Furniture against the walls and free-standing in the cell ``lo``-``hi``, clutter on surfaces."""
    wall_kinds, free_kinds = kinds
    density = rng.uniform(0.5, 2.0) * density_scale
    faces = [
        (w, n)
        for w in walls
        for n in w.faces()
        if lo[1 - w.axis] - 0.01 <= w.face_coord(n) <= hi[1 - w.axis] + 0.01 and w.a < hi[w.axis] and w.b > lo[w.axis]
    ]
    area = float(np.prod(hi - lo))
    n_wall = min(12, int(rng.integers(3, 5 + area // 2.5)))
    for k in range(n_wall):
        kind = wall_kinds[k] if k < len(wall_kinds) else wall_kinds[int(rng.integers(0, len(wall_kinds)))]
        piece = WALL_PIECES[kind](rng)
        for _ in range(15):
            w, n = faces[int(rng.integers(0, len(faces)))]
            s = rng.uniform(w.a + piece.width / 2, max(w.a + piece.width / 2 + 1e-3, w.b - piece.width / 2))
            c = w.point(s, n, piece.depth / 2 + 0.035, 0.0)
            if not ((c[:2] > lo).all() and (c[:2] < hi).all()):
                continue
            normal = np.zeros(2)
            normal[1 - w.axis] = n
            yaw = float(np.arctan2(normal[1], normal[0]) - np.pi / 2)
            if place_piece(rng, lay, piece, c, yaw, density):
                break
    n_free = min(10, int(rng.integers(2, 4 + area // 3))) if free_kinds else 0
    for k in range(n_free):
        kind = free_kinds[k] if k < len(free_kinds) else free_kinds[int(rng.integers(0, len(free_kinds)))]
        piece = FREE_PIECES[kind](rng)
        for _ in range(15):
            c = np.array([rng.uniform(lo[0] + 0.3, hi[0] - 0.3), rng.uniform(lo[1] + 0.3, hi[1] - 0.3), 0.0])
            yaw = float(rng.choice([0.0, np.pi / 2])) if kind == "table" else float(rng.uniform(0, 2 * np.pi))
            if place_piece(rng, lay, piece, c, yaw, density):
                if kind == "table":
                    _chairs_around(rng, lay, piece, c, yaw, density)
                break
    for _ in range(min(40, int(rng.poisson(density * area * 0.4)))):  # floor clutter
        c = np.array([rng.uniform(lo[0] + 0.1, hi[0] - 0.1), rng.uniform(lo[1] + 0.1, hi[1] - 0.1), 0.0])
        s = rng.uniform(0.05, 0.2)
        if lay.fits(c - s, c + s, margin=0.0):
            clutter_item(lay.builder, rng, c, s)
            lay.blocked.append((c - s, c + s))
    if rng.random() < 0.4:  # a rug
        c = (lo + hi) / 2 + rng.uniform(-0.5, 0.5, 2)
        s = np.minimum(hi - lo - 0.4, rng.uniform(1.0, 3.0, 2))
        if (s > 0.5).all():
            lay.builder.add_box((c[0], c[1], 0.005), (s[0], s[1], 0.01))


def _chairs_around(rng, lay: Layout, table: Piece, c: np.ndarray, yaw: float, density: float) -> None:
    rot = rotation_z(yaw)
    spots = []
    for along in np.arange(-table.width / 2 + 0.35, table.width / 2 - 0.3, 0.6):
        spots += [((along, table.depth / 2 + 0.3), np.pi), ((along, -table.depth / 2 - 0.3), 0.0)]
    for (x, y), face in spots:
        if rng.random() < 0.7:
            p = c + rot @ np.array([x, y, 0.0])
            place_piece(rng, lay, FREE_PIECES["chair"](rng), p, yaw + face + rng.uniform(-0.3, 0.3), density)
