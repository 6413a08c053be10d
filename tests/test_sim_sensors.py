"""Sensor models: beam patterns, fields of view, range limits, noise and dropouts, on real ray casting."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d.sim.mesh import MeshBuilder
from bufferx_o3d.sim.raycast import RayCaster
from bufferx_o3d.sim.sensors import (
    SENSORS,
    DepthCamera,
    SpinningLidar,
    TerrestrialScanner,
    get_sensor,
    hokuyo_rotating,
    kinect,
    livox_avia,
)
from bufferx_o3d.sim.trajectories import look_at, pose_from_ypr
from bufferx_o3d.transforms import transform_points


def _box_room(half: float, height: float = 3.0) -> RayCaster:
    """The inside of a closed box (walls 0.2 m thick) around the origin, floor at z = -1.5."""
    b = MeshBuilder()
    h, z0 = half, -1.5
    for lo, hi in [
        ((-h - 0.2, -h - 0.2, z0 - 0.2), (h + 0.2, h + 0.2, z0)),
        ((-h - 0.2, -h - 0.2, z0 + height), (h + 0.2, h + 0.2, z0 + height + 0.2)),
        ((-h - 0.2, -h - 0.2, z0), (-h, h + 0.2, z0 + height)),
        ((h, -h - 0.2, z0), (h + 0.2, h + 0.2, z0 + height)),
        ((-h, -h - 0.2, z0), (h, -h, z0 + height)),
        ((-h, h, z0), (h, h + 0.2, z0 + height)),
    ]:
        b.add_box_minmax(lo, hi)
    b.add_box((1.5, 0.5, -0.5), (0.6, 0.6, 2.0))  # a pillar to make occlusions
    return RayCaster(b.build())


def _elevations(points: np.ndarray) -> np.ndarray:
    return np.degrees(np.arcsin(points[:, 2] / np.linalg.norm(points, axis=1)))


def _rings(elevations: np.ndarray, gap_deg: float = 0.05) -> np.ndarray:
    """Distinct beam elevations: sorted values split where they jump by more than ``gap_deg``."""
    s = np.sort(elevations)
    starts = np.concatenate([[0], np.flatnonzero(np.diff(s) > gap_deg) + 1])
    return s[starts]


@pytest.mark.parametrize(
    "name,beams,columns",
    [
        ("vlp16", 16, 1800),
        ("hdl64e", 64, 2000),
        ("os1_64", 64, 1024),
        ("os0_128", 128, 1024),
        ("os2_128", 128, 1024),
        ("laser_bear_honeycomb", 64, 2650),
    ],
)
def test_spinning_lidar_rings(name, beams, columns):
    lidar = get_sensor(name)
    assert isinstance(lidar, SpinningLidar) and lidar.rings == beams
    pts = lidar.scan(_box_room(4.0), np.eye(4), np.random.default_rng(0))
    rings = _rings(_elevations(pts))
    assert len(rings) == beams  # noise is along the beam, so every return keeps its ring's elevation
    az = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    ring0 = np.isclose(_elevations(pts), rings[0], atol=1e-3)
    step = np.diff(np.unique(np.round(az[ring0], 3)))
    assert np.median(step) == pytest.approx(360.0 / columns, rel=1e-2)


def test_vlp16_elevation_table_and_honeycomb_stagger():
    el = np.asarray(get_sensor("vlp16").elevations_deg)
    np.testing.assert_allclose(np.sort(el), np.arange(-15, 16, 2))
    hdl = np.sort(np.asarray(get_sensor("hdl64e").elevations_deg))
    assert hdl.min() == pytest.approx(-24.33) and hdl.max() == pytest.approx(2.0)
    assert np.diff(hdl[hdl > -8.5]).mean() < np.diff(hdl[hdl < -8.5]).mean()  # denser upper block
    hc = get_sensor("laser_bear_honeycomb")
    d = hc.ray_directions(np.random.default_rng(0)).reshape(hc.rings, hc.columns, 3)
    a0, a1 = np.arctan2(d[0, 0, 1], d[0, 0, 0]), np.arctan2(d[1, 0, 1], d[1, 0, 0])
    assert np.degrees(a1 - a0) == pytest.approx(180.0 / hc.columns, rel=1e-6)


def test_range_limits_noise_and_mesh_distance_for_every_sensor():
    rng = np.random.default_rng(1)
    caster = _box_room(5.0)
    for name in SENSORS:
        sensor = get_sensor(name)
        if isinstance(sensor, TerrestrialScanner):
            sensor = TerrestrialScanner(
                name="coarse_tls",
                min_range=sensor.min_range,
                max_range=sensor.max_range,
                sigma=sensor.sigma,
                step_deg=1.0,
            )
        if isinstance(sensor, DepthCamera):
            near = sensor.max_range < 2.0  # the object scanner looks at the pillar from 0.6 m
            T = look_at(np.array([0.6 if near else -2.0, 0.5 if near else -1.0, 0.0]), np.array([1.5, 0.5, -0.5]))
        else:
            T = pose_from_ypr(np.array([-0.5, -1.0, 0.0]), 0.3)
        pts = sensor.scan(caster, T, rng)
        assert len(pts) > 500, name
        r = pts[:, 2] if isinstance(sensor, DepthCamera) else np.linalg.norm(pts, axis=1)
        slack = 6 * float(sensor.range_sigma(np.array([sensor.max_range]))[0]) + 1e-3
        assert r.min() >= sensor.min_range - slack and r.max() <= sensor.max_range + slack, name
        world = transform_points(T, pts)
        d = caster.distance(world)
        sig = sensor.range_sigma(r) * (3.0 if sensor.incidence_gain else 1.0)
        assert np.mean(d <= 5 * sig + 1e-4) > 0.99, name  # re-projected returns lie on the surfaces


def test_kinect_noise_grows_with_depth_and_projector_shadows():
    b = MeshBuilder()
    b.add_box((0.0, 0.0, 3.0), (20.0, 20.0, 0.01))  # a wall across the optical axis (camera looks along +z)
    wall = RayCaster(b.build())
    rng = np.random.default_rng(2)
    cam = kinect(160, 120)
    for z in (1.0, 2.5):
        T = np.eye(4)
        T[2, 3] = 3.0 - z
        pts = cam.scan(wall, T, rng)
        assert np.std(pts[:, 2]) == pytest.approx(0.0012 + 0.0019 * (z - 0.4) ** 2, rel=0.15)
    b.add_box((0.0, 0.0, 1.5), (0.3, 0.3, 0.3))  # an object in front of the wall casts a projector shadow
    scene = RayCaster(b.build())
    T = np.eye(4)
    full = DepthCamera(**{**cam.__dict__, "baseline": 0.0, "dropout": 0.0, "name": "no_projector"})
    shadowed = DepthCamera(**{**cam.__dict__, "dropout": 0.0})
    n_full = len(full.scan(scene, T, rng))
    n_shadow = len(shadowed.scan(scene, T, rng))
    assert 0.005 * n_full < n_full - n_shadow < 0.2 * n_full


def test_grazing_returns_are_dropped():
    b = MeshBuilder()
    b.add_box((0.0, 0.0, -0.05), (400.0, 400.0, 0.1))
    floor = RayCaster(b.build())
    lidar = get_sensor("os0_128")
    T = pose_from_ypr(np.array([0.0, 0.0, 1.0]), 0.0)
    pts = lidar.scan(floor, T, np.random.default_rng(3))
    kept = np.round(_elevations(pts), 3)
    for el in np.asarray(lidar.elevations_deg):
        cos = np.sin(np.radians(-el))  # incidence on the floor below
        if cos <= 0 or 1.0 / cos > lidar.max_range - 1.0:
            continue
        share = np.mean(np.isclose(kept, round(el, 3), atol=2e-3)) * len(pts) / lidar.columns
        expected = min(cos / lidar.grazing_cos, 1.0) * (1 - lidar.dropout)
        assert share == pytest.approx(expected, abs=0.06), el


def test_solid_state_and_rotating_patterns():
    rng = np.random.default_rng(4)
    avia = livox_avia()
    a, b = avia.ray_directions(rng), avia.ray_directions(rng)
    assert len(a) == 24_000
    az, el = np.degrees(np.arctan2(a[:, 1], a[:, 0])), np.degrees(np.arcsin(a[:, 2]))
    assert np.abs(az).max() <= 35.2 + 1e-6 and np.abs(el).max() <= 38.6 + 1e-6
    assert not np.allclose(a, b)  # non-repetitive: a new pattern every frame

    def coverage(d: np.ndarray) -> int:
        cells = np.floor(np.degrees(np.stack([np.arctan2(d[:, 1], d[:, 0]), np.arcsin(d[:, 2])], 1)) / 1.0)
        return len(np.unique(cells, axis=0))

    assert coverage(np.concatenate([a, b])) > coverage(a)
    aeva = get_sensor("aeva_aeries2").ray_directions(rng)
    assert np.degrees(np.abs(np.arctan2(aeva[:, 1], aeva[:, 0]))).max() == pytest.approx(60.0, abs=0.1)
    assert np.degrees(np.abs(np.arcsin(aeva[:, 2]))).max() < 15.5
    hok = hokuyo_rotating()
    d = hok.ray_directions(rng)
    assert len(d) == 1081 * hok.lines
    assert np.degrees(np.arccos(d[:, 2])).max() == pytest.approx(135.0, abs=1e-6)  # blind wedge below
    tls = get_sensor("faro_focus").ray_directions(rng)
    el = np.degrees(np.arcsin(np.clip(tls[:, 2], -1, 1)))
    assert el.min() == pytest.approx(-60.0) and el.max() == pytest.approx(90.0, abs=1e-6)


def test_bad_inputs():
    with pytest.raises(ValueError, match="unknown sensor"):
        get_sensor("velodyne-99")
    with pytest.raises(ValueError, match="4x4"):
        get_sensor("vlp16").scan(_box_room(3.0), np.eye(3), np.random.default_rng(0))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="rotation"):
        get_sensor("vlp16").scan(_box_room(3.0), bad, np.random.default_rng(0))
