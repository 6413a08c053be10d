"""Building interiors beyond room level (TIERS-like): a long corridor with classrooms, offices and labs
on both sides, an open hall and a stairwell, all with doors, windows, trim and furniture."""

from __future__ import annotations

import numpy as np

from ..mesh import MeshBuilder
from .base import Scene
from .furniture import FREE_PIECES, table
from .rooms import (
    ROOM_TYPES,
    Layout,
    Wall,
    add_outer_openings,
    build_wall,
    ceiling_details,
    door_opening,
    doorway_zones,
    furnish,
    place_piece,
    plan_free_space,
)

INTERIOR_TYPES = {
    "classroom": (["shelf", "cabinet", "radiator"], []),
    "office": ROOM_TYPES["office"],
    "lab": (["shelf", "cabinet", "kitchen_counter", "shelf"], ["table", "boxes", "cylinder", "chair"]),
    "storage": ROOM_TYPES["storage"],
    "hall": (["shelf", "cabinet"], ["table", "plant", "plant", "chair", "lamp", "cylinder"]),
    "corridor": (["cabinet", "radiator"], ["cylinder", "plant"]),
}


def build_interior(rng: np.random.Generator) -> Scene:
    """One floor of a university building, 30-60 m long."""
    L, B, H = rng.uniform(30.0, 60.0), rng.uniform(14.0, 24.0), rng.uniform(2.8, 3.6)
    wc = rng.uniform(2.2, 3.5)
    yc = rng.uniform(0.35, 0.5) * B
    t_out, t_in = rng.uniform(0.2, 0.35), rng.uniform(0.12, 0.2)
    walls = [
        Wall(0, 0.0, -t_out, L + t_out, t_out, -1),
        Wall(0, B, -t_out, L + t_out, t_out, +1),
        Wall(1, 0.0, 0.0, B, t_out, -1),
        Wall(1, L, 0.0, B, t_out, +1),
    ]
    south = Wall(0, yc, 0.0, L, t_in, 0)
    north = Wall(0, yc + wc, 0.0, L, t_in, 0)
    walls += [south, north]
    cells: list[tuple[np.ndarray, np.ndarray, str]] = [(np.array([0.0, yc]), np.array([L, yc + wc]), "corridor")]
    for corridor_wall, y0, y1 in ((south, 0.0, yc), (north, yc + wc, B)):
        x, specials = 0.0, ["hall", "stairs"] if corridor_wall is south else ["hall"]
        while x < L - 3.0:
            kind = (
                specials.pop(int(rng.integers(0, len(specials))))
                if specials and rng.random() < 0.3
                else str(rng.choice(["classroom", "office", "lab", "storage"], p=[0.4, 0.3, 0.2, 0.1]))
            )
            w = {"hall": rng.uniform(10.0, 16.0), "stairs": rng.uniform(3.0, 4.0)}.get(kind, rng.uniform(4.0, 10.0))
            x1 = min(L, x + w) if L - (x + w) > 3.0 else L
            if kind == "hall":
                corridor_wall.openings.append((x + 0.5, x1 - 0.5, 0.0, H - 0.3, "opening"))
            else:
                corridor_wall.openings.append(door_opening(rng, x, x1))
            if x1 < L:
                walls.append(Wall(1, x1, y0, y1, t_in, 0))
            cells.append((np.array([x, y0]), np.array([x1, y1]), kind))
            x = x1
    add_outer_openings(rng, walls[:4], H)
    lay = Layout(MeshBuilder(), [])
    b = lay.builder
    b.add_box_minmax((-t_out, -t_out, -0.1), (L + t_out, B + t_out, 0.0))
    b.add_box_minmax((-t_out, -t_out, H), (L + t_out, B + t_out, H + 0.1))
    for w in walls:
        build_wall(rng, lay, w, H)
    ceiling_details(rng, b, [(lo, hi) for lo, hi, _ in cells], H)
    doorways = doorway_zones(walls)
    lay.blocked += doorways
    for lo, hi, kind in cells:
        if kind == "stairs":
            _stairs(rng, lay, lo, hi, H)
            continue
        if kind == "classroom":
            _desk_rows(rng, lay, lo, hi)
        furnish(rng, lay, walls, lo, hi, INTERIOR_TYPES[kind], 0.5 if kind == "corridor" else 1.0)
    free = plan_free_space(np.array([-t_out, -t_out]), np.array([L + t_out, B + t_out]), lay, walls, doorways)
    mesh = b.build()
    meta = {
        "scene": "interior",
        "size_m": [round(L, 2), round(B, 2), round(H, 2)],
        "rooms": [kind for _, _, kind in cells],
        "triangles": mesh.num_triangles,
    }
    return Scene(
        kind="interior", mesh=mesh, free=free.eroded(0.4), meta=meta, landmarks=np.array(lay.landmarks).reshape(-1, 3)
    )


def _desk_rows(rng, lay: Layout, lo: np.ndarray, hi: np.ndarray) -> None:
    """Rows of tables with chairs behind them, all facing the room's front (+x)."""
    size = hi - lo
    nx = max(1, int((size[0] - 2.0) / 1.6))
    ny = max(1, int((size[1] - 1.2) / 1.8))
    for i in range(nx):
        for j in range(ny):
            c = np.array(
                [lo[0] + 1.5 + (i + 0.5) * (size[0] - 2.0) / nx, lo[1] + 0.6 + (j + 0.5) * (size[1] - 1.2) / ny, 0.0]
            )
            piece = table(rng, max_width=1.4, max_depth=0.6)
            if place_piece(rng, lay, piece, c, np.pi / 2, 0.5) and rng.random() < 0.85:
                place_piece(
                    rng,
                    lay,
                    FREE_PIECES["chair"](rng),
                    c - np.array([0.65, 0.0, 0.0]),
                    -np.pi / 2 + rng.normal(0, 0.2),
                    0.0,
                )


def _stairs(rng, lay: Layout, lo: np.ndarray, hi: np.ndarray, H: float) -> None:
    """A straight flight up to a landing, with a handrail, along the stairwell's long side."""
    b = lay.builder
    rise, run = rng.uniform(0.15, 0.18), rng.uniform(0.26, 0.3)
    width = min(1.4, (hi[0] - lo[0]) / 2 - 0.1)
    n = int((H * 0.5) / rise)
    x0 = lo[0] + 0.1
    y = lo[1] + 0.5
    for k in range(n):
        b.add_box_minmax((x0, y + k * run, 0.0), (x0 + width, y + (k + 1) * run, (k + 1) * rise))
    top = y + n * run
    b.add_box_minmax((lo[0] + 0.1, top, 0.0), (hi[0] - 0.1, min(hi[1] - 0.1, top + 1.5), n * rise))
    b.add_cylinder_between((x0 + width, y, 0.9), (x0 + width, top, n * rise + 0.9), 0.025)
    for k in range(0, n, 3):
        b.add_cylinder_between(
            (x0 + width, y + k * run, (k + 1) * rise), (x0 + width, y + k * run, (k + 1) * rise + 0.9), 0.015
        )
    lay.blocked.append((np.array([lo[0], y]), np.array([x0 + width + 0.1, top + 1.5])))
