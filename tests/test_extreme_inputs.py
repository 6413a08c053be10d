"""Extreme but valid inputs: units, planar and duplicated points, strided views. Each case pins its outcome:
registered within the pair's criteria, or refused with the reason (``success`` False, the identity) — never a
confident wrong pose."""

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.config import PatchConfig
from bufferx_o3d.io import as_points
from bufferx_o3d.transforms import rotation_error, translation_error
from bufferx_o3d.weights import bundled_weights_available

from conftest import apply, rigid

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="bundled weights not present")


@pytest.fixture(scope="module")
def reg():
    return BufferX()


@pytest.fixture(scope="module")
def light():
    return BufferX(BufferXConfig(patch=PatchConfig(num_keypoints=600)))


def errors(T_est, T_gt):
    return translation_error(T_est, T_gt), rotation_error(T_est, T_gt)


def test_a_room_in_millimetres_names_the_units(reg, room_pair):
    # The metric floors (voxel >= 1 mm, radius <= r_max = 5 m) assume metres: in millimetres the room is 4 km wide
    # with points 20 m apart, so patches of at most 5 m hold no second point; refused before the search runs.
    src, tgt, _ = room_pair
    r = reg.register(src * 1000.0, tgt * 1000.0)
    assert not r.success and r.cause == "units_mm" and "millimetres" in r.message
    assert np.array_equal(r.transformation, np.eye(4)) and r.num_matches == 0


def test_a_room_in_kilometres_names_the_units(reg, room_pair):
    src, tgt, _ = room_pair
    r = reg.register(src / 1000.0, tgt / 1000.0)
    assert not r.success and r.cause == "units_km" and "kilometres" in r.message
    assert np.array_equal(r.transformation, np.eye(4))


def test_a_centimetre_object_is_refused_not_misregistered(reg, room_pair):
    # 1 cm across: the voxel (1.5 mm) and the solver's distance (3 voxels) are a sixth and half of the object, so any
    # pose would pass the consensus (before the extent check, such clouds came back as successes with wrong poses).
    src, _, _ = room_pair
    tiny = src / np.ptp(src, axis=0).max() * 0.01
    r = reg.register(tiny, apply(rigid(np.random.default_rng(1), 0.001), tiny))
    assert not r.success and r.cause == "units_km" and np.array_equal(r.transformation, np.eye(4))


def test_duplicated_points_register_like_the_originals(light, room_pair):
    src, tgt, T = room_pair
    r = light.register(np.repeat(src, 3, axis=0), np.repeat(tgt, 2, axis=0))
    rte, rre = errors(r.transformation, T)
    assert r.success and rte < 0.3 and rre < 15


def test_strided_and_fortran_views_read_the_right_coordinates(light, room_pair):
    # Views into wider, reordered buffers must yield the points they show: compared with clouds built without
    # any view (every other row of the source, taken by index into a fresh array), not with copies of the views.
    src, tgt, _ = room_pair
    rows = np.arange(0, len(src), 2)
    clean = np.array([src[k] for k in rows])
    buffer = np.column_stack([np.full(len(src), 7.0), src, -np.ones(len(src))])  # x y z in columns 1-3
    wide = buffer[::2, 1:4]  # stride 2 rows, 5 columns
    fortran = np.asfortranarray(clean)
    transposed = np.ascontiguousarray(clean.T).T
    for view in (wide, fortran, transposed):
        assert not view.flags.c_contiguous
        assert np.array_equal(as_points(view), clean)
    expected = light.register(clean, tgt).transformation
    for view in (wide, fortran):
        assert np.array_equal(light.register(view, tgt).transformation, expected)


def test_a_plane_is_refused_as_flat(light):
    # A plane's shift and turn within itself show only in where its points happen to lie: an exact copy sometimes
    # registers on that pattern (1,000 points over 1 m: with one seed, not with another), a second scan never would.
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.random((4000, 2)) * 10, np.zeros(4000)])
    r = light.register(plane, plane + [1.0, 0.0, 0.0])
    assert not r.success and r.cause == "flat" and "flat" in r.message
    assert np.array_equal(r.transformation, np.eye(4)) and r.num_matches == 0


def test_utm_offset_with_the_sensor_position_registers_like_at_the_origin(light, room_pair):
    # In map / UTM coordinates the sensor's position is unknown, so patch axes face the cloud centre instead and
    # the result differs from the sensor-frame one; given the sensor position, it is the same registration.
    src, tgt, T = room_pair
    off = np.array([4.5e5, 5.2e6, 35.0])
    at_origin = light.register(src, tgt)
    far = light.register(src + off, tgt + off, source_viewpoint=off, target_viewpoint=off)
    S = np.eye(4)
    S[:3, 3] = off
    back = np.linalg.inv(S) @ far.transformation @ S  # the far pose expressed at the origin
    assert at_origin.success and far.success
    rte, rre = errors(at_origin.transformation, T)
    assert rte < 0.3 and rre < 15
    assert np.abs(back - at_origin.transformation).max() < 1e-3
    with pytest.raises(ValueError, match="source_viewpoint"):
        light.register(src, tgt, source_viewpoint=[0.0, np.nan, 0.0])
