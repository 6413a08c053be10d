"""Every scene type builds, is seeded, hosts its platform, and scans re-projected with their pose lie on it."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d.sim.raycast import RayCaster
from bufferx_o3d.sim.scenes import (
    PlacementError,
    build_campus,
    build_forest,
    build_interior,
    build_object,
    build_room,
    build_streets,
)
from bufferx_o3d.sim.scenes.objects import OBJECT_KINDS
from bufferx_o3d.sim.sensors import get_sensor, structured_light_scanner
from bufferx_o3d.sim.trajectories import (
    ground_robot_trajectory,
    handheld_trajectory,
    orbit_views,
    tripod_stations,
    vehicle_trajectory,
)
from bufferx_o3d.transforms import transform_points

CASES = {
    "room": (lambda r: build_room(r, apartment=False), lambda s, r: handheld_trajectory(s, 3, r), "kinect"),
    "apartment": (lambda r: build_room(r, apartment=True), lambda s, r: handheld_trajectory(s, 3, r), "iphone_lidar"),
    "interior": (build_interior, lambda s, r: ground_robot_trajectory(s, 3, r, 0.1, 1.0), "os0_128"),
    "streets": (lambda r: build_streets(r, size=70.0), lambda s, r: vehicle_trajectory(s, 3, r), "hdl64e"),
    "campus": (
        lambda r: build_campus(r, size=60.0),
        lambda s, r: ground_robot_trajectory(s, 3, r, 0.15, 0.45, jitter_deg=2.0),
        "vlp16",
    ),
    "forest": (
        lambda r: build_forest(r, size=30.0, gazebo=True),
        lambda s, r: tripod_stations(s, 3, r, (3.0, 6.0)),
        "hokuyo_utm30lx_rotating",
    ),
}


@pytest.mark.parametrize("kind", list(CASES))
def test_scene_builds_hosts_platform_and_scans_lie_on_mesh(kind):
    build, platform, sensor_name = CASES[kind]
    scene = build(np.random.default_rng(5))
    again = build(np.random.default_rng(5))
    assert scene.mesh.vertices.tobytes() == again.mesh.vertices.tobytes()  # seeded
    assert scene.mesh.num_triangles > 1000 and scene.free is not None and scene.free.free.any()
    rng = np.random.default_rng(6)
    poses = platform(scene, rng)
    xy = np.array([T[:2, 3] for T in poses])
    assert scene.free.is_free(xy).all() or kind == "streets"  # vehicles drive on roads, not in free space
    sensor = get_sensor(sensor_name)
    caster = RayCaster(scene.mesh)
    T = poses[-1]
    pts = sensor.scan(caster, T, rng)
    assert len(pts) > 2000
    d = caster.distance(transform_points(T, pts))
    r = pts[:, 2] if sensor_name in ("kinect", "iphone_lidar") else np.linalg.norm(pts, axis=1)
    sig = sensor.range_sigma(r) * (3.0 if sensor.incidence_gain else 1.0)
    assert np.mean(d <= 5 * sig + 1e-4) > 0.99


@pytest.mark.parametrize("kind", OBJECT_KINDS)
def test_objects_are_table_top_sized_and_scannable(kind):
    scene = build_object(np.random.default_rng(7), kind)
    lo, hi = scene.mesh.bounds()
    assert 0.1 - 1e-6 <= (hi - lo).max() <= 0.5 + 1e-6 and lo[2] == pytest.approx(0.0, abs=1e-6)
    rng = np.random.default_rng(8)
    size = scene.meta["size_m"]
    T = orbit_views(scene, 1, rng, distance=(1.3 * size + 0.1, 2.0 * size + 0.2))[0]
    caster = RayCaster(scene.mesh)
    pts = structured_light_scanner().scan(caster, T, rng)
    assert len(pts) > 1000
    d = caster.distance(transform_points(T, pts))
    assert np.median(d) < 5e-4


def test_vehicle_loop_revisits_and_handheld_is_smooth():
    scene = build_streets(np.random.default_rng(9), size=70.0)
    poses = vehicle_trajectory(scene, 400, np.random.default_rng(10), loop=True)
    pos = np.array([T[:3, 3] for T in poses])
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert 0.95 < steps.mean() < 1.05 and steps.min() > 0.7 and steps.max() < 1.3  # speed varies, smoothly
    assert steps.std() > 0.03 and np.abs(np.diff(steps)).max() < 0.1
    d = np.linalg.norm(pos[:, None, :2] - pos[None, :, :2], axis=2)
    gap = np.abs(np.arange(400)[:, None] - np.arange(400)[None])
    assert (d[gap > 100] < 2.0).any()  # the drive comes back to where it was
    room = build_room(np.random.default_rng(11))
    cam = handheld_trajectory(room, 60, np.random.default_rng(12))
    z = np.array([T[:3, 2] for T in cam])
    turn = np.degrees(np.arccos(np.clip(np.sum(z[1:] * z[:-1], axis=1), -1, 1)))
    assert turn.max() < 5.0  # degrees per frame: a smooth handheld motion


def test_placement_error_when_no_room():
    scene = build_room(np.random.default_rng(0))
    scene.free.free[:] = False
    with pytest.raises(PlacementError):
        handheld_trajectory(scene, 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown object kind"):
        build_object(np.random.default_rng(0), "teapot")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cars_never_drive_through_campus_buildings(seed):
    # An L-shaped wing placed without checking the roads once stood on a lane of the kaist-like campus of seed 1,
    # so the car drove through it and its forward-looking LiDAR returned nothing (generate_sequence('kaist-like',
    # 400, 1) had empty scans). Here: the scene and 400-frame loop of generate_sequence, then straight down from
    # 0.6 m above each sensor position nothing may stand taller than 1 m (tree crowns hang higher).
    from bufferx_o3d.sim.generate import _sensors, scene_rng
    from bufferx_o3d.sim.presets import get_preset
    from bufferx_o3d.sim.raycast import RayCaster

    preset = get_preset("kaist-like")
    rng = scene_rng(seed, 0)
    scene = preset.scene(rng)
    _sensors(preset, rng)
    sensors = np.array([T[:3, 3] for T in preset.trajectory(scene, 400, rng, loop=True)])
    t, _ = RayCaster(scene.mesh).cast(sensors + [0.0, 0.0, 0.6], np.tile([0.0, 0.0, -1.0], (len(sensors), 1)))
    assert np.all(t > 1.5), f"frames {np.flatnonzero(t <= 1.5).tolist()} are inside something"


def test_streets_have_a_crowned_uneven_road_and_cars_move_like_cars():
    """A perfect plane and exact 10 m translations made every scan's ground rings identical in the sensor
    frame (the identity translation then matched); roads are crowned and uneven, and poses ten metres
    apart differ in attitude, not only in position."""
    scene = build_streets(np.random.default_rng(3), size=70.0)
    xy = np.random.default_rng(4).uniform(-30, 30, size=(2000, 2))
    z = scene.ground_height(xy)
    assert 0.003 < z.std() < 0.1 and np.abs(z).max() < 0.2  # centimetres of relief and crown, below the curbs
    caster = RayCaster(scene.mesh)
    down = np.concatenate([xy, np.full((len(xy), 1), 5.0)], axis=1)
    hit = caster.cast(down, np.tile([0.0, 0.0, -1.0], (len(xy), 1)))[0]
    g = scene.ground
    centre = np.minimum(np.abs(xy[:, :1] - g.xs[None]).min(1), np.abs(xy[:, 1:] - g.ys[None]).min(1))
    road = centre < g.half - 2.5  # inside the carriageway, clear of curbs and parked cars
    assert road.sum() > 100
    agree = np.abs((5.0 - hit[road]) - z[road]) < 0.01  # the mesh is the surface vehicles stand on
    assert agree.mean() > 0.9
    poses = vehicle_trajectory(scene, 60, np.random.default_rng(5))
    rel = [np.linalg.inv(poses[k]) @ poses[k + 10] for k in range(0, 50, 5)]
    tilt = [np.degrees(np.arccos(np.clip(T[2, 2], -1, 1))) for T in rel]
    assert max(tilt) > 0.05  # pitch / roll change between scans
    assert len({round(float(np.linalg.norm(T[:3, 3])), 2) for T in rel}) > 3  # not one fixed gap


def test_inside_tells_points_in_closed_objects_from_points_around_them():
    from bufferx_o3d.sim.mesh import MeshBuilder
    from bufferx_o3d.sim.scenes.terrain import HeightField

    b = MeshBuilder()
    HeightField.random(np.random.default_rng(0), 0.5, (20.0, 40.0)).add_mesh(
        b, np.array([-10, -10]), np.array([10, 10]), 1.0
    )
    b.add_box((0.0, 0.0, 1.0), (4.0, 2.0, 1.0), yaw=0.3)  # a car body
    for c in ((5.0, 0.0, 1.0), (5.6, 0.3, 1.2)):  # a bush of two overlapping spheres
        b.add_sphere(c, 0.8)
    b.add_box((-5.0, 5.0, 2.5), (3.0, 3.0, 0.2))  # a roof to stand under
    caster = RayCaster(b.build())
    points = np.array(
        [[0.0, 0.0, 1.0], [1.5, 0.3, 0.8], [5.2, 0.1, 1.1], [0.0, 3.0, 1.5], [-5.0, 5.0, 1.5], [9.0, -9.0, 4.0]]
    )
    np.testing.assert_array_equal(caster.inside(points), [True, True, True, False, False, False])


def _sensor_positions(preset_name, seed, index, guarded):
    """Scene ``index`` of ``seed`` and the sensor positions of its trajectory, drawn as generate_pairs does
    (``guarded``) or by the preset's trajectory alone."""
    from bufferx_o3d.sim.generate import _sensors, platform_poses, scene_rng
    from bufferx_o3d.sim.presets import get_preset

    preset = get_preset(preset_name)
    rng = scene_rng(seed, index)
    scene = preset.scene(rng)
    _sensors(preset, rng)
    n = preset.poses_per_scene()
    poses = platform_poses(preset, scene, n, rng) if guarded else preset.trajectory(scene, n, rng)
    return scene, np.array([T[:3, 3] for T in poses])


@pytest.mark.parametrize(("preset_name", "seed", "index"), [("mit-like", 6001, 1), ("eth-like", 6001, 2)])
def test_no_simulated_sensor_stands_inside_an_object(preset_name, seed, index):
    # A wheeled robot of mit-like tuning seed 6001 drove through a parked car (road-side cars are not in the
    # campus free-space map) and an eth-like tripod stood in a bush (a bush reaches past its marked footprint);
    # those scans saw the inside of the object only, 95% of their returns within 1.7 m. The preset's trajectory
    # is drawn again when a sensor would stand inside an object.
    scene, raw = _sensor_positions(preset_name, seed, index, guarded=False)
    caster = RayCaster(scene.mesh)
    assert caster.inside(raw).any()  # this scene's first trajectory does put a sensor inside something
    _, guarded = _sensor_positions(preset_name, seed, index, guarded=True)
    assert not caster.inside(guarded).any()


def test_a_trajectory_clear_of_objects_is_kept_as_drawn():
    scene, raw = _sensor_positions("mit-like", 6001, 0, guarded=False)
    assert not RayCaster(scene.mesh).inside(raw).any()
    np.testing.assert_array_equal(_sensor_positions("mit-like", 6001, 0, guarded=True)[1], raw)
