"""Pairs built to fool a registration: scenes that repeat themselves, so that a wrong pose fits as well as the
true one (the calibration of ``success``, ``benchmarks/calibration.py``, and its tests).

* :func:`uniform_cubes`: two independent volumes of uniform random points in one 1 m cube (no surfaces: every
  placement that keeps the cubes together fits as well as any other);
* :func:`turned_room`: a square room with the same furniture in each corner, scanned from one spot before and after
  the scanner turned by 90 or 180 deg (the room looks the same after the turn);
* :func:`door_corridor`: a long corridor with identical doors every 3 m, scanned two door spacings apart;
* :func:`building_street`: a street of identical buildings every 15 m, scanned one building apart;
* :func:`flipped_part`: a flat part that is the same after a half turn about its normal, scanned all around
  before and after it was moved (tilted and turned).

Each returns a :class:`bufferx_o3d.datasets.base.RegistrationPair` whose ``T_gt`` maps the source scan into the
target scan's frame (the true motion of the sensor) and whose ``meta['answerable']`` is False: the geometry
barely tells the true pose from its repetition, so a right result is luck and the honest one is a refusal.
"""

from __future__ import annotations

import numpy as np

from ..datasets.base import RegistrationPair, as_criteria
from ..sim.mesh import MeshBuilder, rotation_xyz
from ..sim.raycast import RayCaster
from ..sim.scenes.buildings import building
from ..sim.scenes.furniture import cabinet, table
from ..sim.sensors import get_sensor
from ..sim.trajectories import look_at
from ..transforms import inverse, make_transform, rotation_z, transform_points

INDOOR = {"rte": 0.3, "rre": 15.0}
OUTDOOR = {"rte": 2.0, "rre": 5.0}
FOOLING = ("uniform-cubes", "turned-room-90", "turned-room-180", "door-corridor", "building-street", "flipped-part")
OBJECT = {"rte": 0.01, "rre": 5.0}


def uniform_cubes(points: int = 300_000, seed: int = 0) -> RegistrationPair:
    """Two independent sets of ``points`` uniform random points in the unit cube; ground truth the identity."""
    rng = np.random.default_rng(seed)
    a, b = rng.random((points, 3)), rng.random((points, 3))
    meta = {"answerable": False, "construction": f"{points} uniform points per cloud in a 1 m cube"}
    return RegistrationPair("fooling", f"uniform-cubes/{seed}", a, b, np.eye(4), as_criteria(INDOOR), meta=meta)


def _pose(rng: np.random.Generator, position, yaw: float) -> np.ndarray:
    """A sensor pose at ``position`` with heading ``yaw`` and the small tilt (within 1 deg) and height change (within
    5 cm) of a real platform: a perfectly level sensor would draw the same rings on a flat floor in both scans,
    which match at the identity whatever the scene (docs/results/outdoor-identity.md)."""
    roll, pitch = np.radians(rng.uniform(-1.0, 1.0, 2))
    return make_transform(
        rotation_xyz(roll, pitch, yaw), np.asarray(position, float) + (0, 0, rng.uniform(-0.05, 0.05))
    )


def _scan_pair(mesh: MeshBuilder, sensor: str, P_source: np.ndarray, P_target: np.ndarray, rng) -> tuple:
    caster = RayCaster(mesh.build())
    s = get_sensor(sensor)
    return s.scan(caster, P_source, rng), s.scan(caster, P_target, rng), inverse(P_target) @ P_source


def _room_shell(b: MeshBuilder, half: float, height: float, wall: float = 0.1) -> None:
    b.add_box_minmax((-half - wall, -half - wall, -wall), (half + wall, half + wall, 0.0))  # floor
    b.add_box_minmax((-half - wall, -half - wall, height), (half + wall, half + wall, height + wall))  # ceiling
    for k in range(4):
        R = rotation_z(k * np.pi / 2)
        centre = R @ np.array([half + wall / 2, 0.0, 0.0]) + (0.0, 0.0, height / 2)
        b.add_box(centre, (wall, 2 * half, height), k * np.pi / 2)


def turned_room(turn_deg: float = 90.0, seed: int = 0) -> RegistrationPair:
    """A 6 m square room whose furniture repeats every ``turn_deg`` (90: the same table and cabinet in each corner;
    180: in two opposite corners), scanned by a 3D LiDAR 5 cm from the centre before and after it turned by
    ``turn_deg`` about itself."""
    if turn_deg not in (90.0, 180.0):
        raise ValueError(f"turn_deg must be 90 or 180, got {turn_deg!r}")
    rng = np.random.default_rng(seed)
    half, height = 3.0, 2.8
    b = MeshBuilder()
    _room_shell(b, half, height)
    pieces = [table(np.random.default_rng(seed + 1)), cabinet(np.random.default_rng(seed + 2))]
    for k in range(int(round(360 / turn_deg))):
        yaw = np.radians(k * turn_deg)
        R = rotation_z(yaw)
        b.add_builder(pieces[0].geometry, R, R @ np.array([1.6, 1.2, 0.0]))
        b.add_builder(pieces[1].geometry, R @ rotation_z(np.pi / 2), R @ np.array([2.5, -1.8, 0.0]))
    position = np.array([0.05, 0.02, 1.2])
    P_s, P_t = _pose(rng, position, 0.2), _pose(rng, position, 0.2 + np.radians(turn_deg))
    src, tgt, T = _scan_pair(b, "os0_128", P_s, P_t, rng)
    meta = {"answerable": False, "construction": f"square room with {turn_deg:g} deg symmetric furniture"}
    return RegistrationPair("fooling", f"turned-room-{turn_deg:g}/{seed}", src, tgt, T, as_criteria(INDOOR), meta=meta)


def door_corridor(seed: int = 0, spacing: float = 3.0, length: float = 60.0) -> RegistrationPair:
    """A corridor ``length`` m long, 2.2 m wide, with identical door frames every ``spacing`` m on both sides,
    scanned by a 3D LiDAR at its middle and two door spacings further along."""
    rng = np.random.default_rng(seed)
    w, height, wall = 1.1, 2.7, 0.15
    b = MeshBuilder()
    b.add_box_minmax((-length / 2, -w - wall, -0.1), (length / 2, w + wall, 0.0))
    b.add_box_minmax((-length / 2, -w - wall, height), (length / 2, w + wall, height + 0.1))
    b.add_box_minmax((-length / 2, w, 0.0), (length / 2, w + wall, height))  # walls
    b.add_box_minmax((-length / 2, -w - wall, 0.0), (length / 2, -w, height))
    for x in np.arange(-length / 2 + spacing / 2, length / 2, spacing):
        for side in (-1, 1):
            y = side * (w - 0.04)
            b.add_box((x - 0.5, y, 1.05), (0.08, 0.1, 2.1))  # jambs
            b.add_box((x + 0.5, y, 1.05), (0.08, 0.1, 2.1))
            b.add_box((x, y, 2.14), (1.08, 0.1, 0.08))  # lintel
            b.add_box((x, side * (w - 0.01), 1.05), (0.9, 0.02, 2.05))  # the door leaf, slightly proud
            b.add_box((x + 0.35, side * (w - 0.06), 1.0), (0.12, 0.06, 0.03))  # handle
    for x_end in (-length / 2, length / 2):
        b.add_box((x_end, 0.0, height / 2), (0.1, 2 * w, height))
    P_s, P_t = _pose(rng, (0.4, 0.2, 1.0), 0.05), _pose(rng, (0.4 + 2 * spacing, -0.1, 1.0), -0.05)
    src, tgt, T = _scan_pair(b, "os1_64", P_s, P_t, rng)
    meta = {"answerable": False, "construction": f"corridor with identical doors every {spacing:g} m"}
    return RegistrationPair("fooling", f"door-corridor/{seed}", src, tgt, T, as_criteria(OUTDOOR), meta=meta)


def building_street(seed: int = 0, spacing: float = 15.0, buildings: int = 12) -> RegistrationPair:
    """A straight street with ``buildings`` identical buildings on each side every ``spacing`` m, scanned by a
    vehicle's LiDAR (1.73 m up) at the middle and one building further along."""
    rng = np.random.default_rng(seed)
    b = MeshBuilder()
    length = buildings * spacing
    b.add_box_minmax((-length / 2 - 20, -40, -0.2), (length / 2 + 20, 40, 0.0))
    house = building(np.random.default_rng(seed + 1), spacing - 3.0, 10.0, 12.0)
    for k in range(buildings):
        x = -length / 2 + (k + 0.5) * spacing
        for side in (-1, 1):
            yaw = 0.0 if side < 0 else np.pi
            b.add_builder(house, rotation_z(yaw), (x, side * 14.0, 0.0))
    P_s, P_t = _pose(rng, (1.0, -2.0, 1.73), 0.03), _pose(rng, (1.0 + spacing, -1.5, 1.73), -0.02)
    src, tgt, T = _scan_pair(b, "hdl64e", P_s, P_t, rng)
    meta = {"answerable": False, "construction": f"street of identical buildings every {spacing:g} m"}
    return RegistrationPair("fooling", f"building-street/{seed}", src, tgt, T, as_criteria(OUTDOOR), meta=meta)


def flipped_part(seed: int = 0, shots: int = 6) -> RegistrationPair:
    """A 30 x 16 cm plate with two blocks at opposite corners and a boss in the middle, the same after a half turn
    about the plate's normal, scanned all around twice (``shots`` structured-light shots from around it, 45 cm
    away, fused into one cloud), tilted and turned at random between the two scans: the truth and the truth
    flipped about the normal fit equally well. A LiDAR's vertical is no axis of it, so a check that turns the
    winner about the vertical only does not see it."""
    rng = np.random.default_rng(seed)
    part = MeshBuilder()
    part.add_box((0.0, 0.0, 0.01), (0.30, 0.16, 0.02))
    for sign in (1.0, -1.0):
        part.add_box((sign * 0.08, sign * 0.04, 0.04), (0.06, 0.05, 0.04))
    part.add_cylinder((0.0, 0.0, 0.045), 0.02, 0.05)
    caster, sensor = RayCaster(part.build()), get_sensor("structured_light_scanner")

    def scanned_all_around() -> np.ndarray:
        clouds = []
        for azimuth in np.linspace(0.0, 2 * np.pi, shots, endpoint=False) + rng.uniform(0.0, 2 * np.pi):
            elevation = rng.uniform(-0.9, 0.9)
            view = np.array(
                [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
            )
            P = look_at(0.45 * view, np.zeros(3), rng.normal(0.0, 0.1))
            clouds.append(transform_points(P, sensor.scan(caster, P, rng)))
        return np.concatenate(clouds)

    source = scanned_all_around()
    moved = make_transform(rotation_xyz(*rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-0.2, 0.2, 3))
    target = transform_points(moved, scanned_all_around())
    meta = {"answerable": False, "construction": f"plate the same after a half turn about its normal, {shots} shots"}
    return RegistrationPair("fooling", f"flipped-part/{seed}", source, target, moved, as_criteria(OBJECT), meta=meta)


def fooling_pair(name: str, seed: int = 0) -> RegistrationPair:
    """One of :data:`FOOLING` by name."""
    builders = {
        "uniform-cubes": lambda: uniform_cubes(seed=seed),
        "turned-room-90": lambda: turned_room(90.0, seed),
        "turned-room-180": lambda: turned_room(180.0, seed),
        "door-corridor": lambda: door_corridor(seed),
        "building-street": lambda: building_street(seed),
        "flipped-part": lambda: flipped_part(seed),
    }
    if name not in builders:
        raise ValueError(f"unknown fooling pair {name!r}; choose one of: {', '.join(FOOLING)}")
    return builders[name]()
