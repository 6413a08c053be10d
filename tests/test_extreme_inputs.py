"""Extreme but valid inputs (issue 8): units, planar and duplicated points, strided views — each registers
correctly or comes back as an honest failure (``success`` False with the reason), never a confident wrong pose."""

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.config import PatchConfig
from bufferx_o3d.weights import bundled_weights_available

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="bundled weights not present")


@pytest.fixture(scope="module")
def reg():
    return BufferX()


@pytest.fixture(scope="module")
def light():
    return BufferX(BufferXConfig(patch=PatchConfig(num_keypoints=600)))


def errors(T_est, T_gt, scale=1.0):
    E = np.linalg.inv(T_gt) @ T_est
    rte = float(np.linalg.norm(T_est[:3, 3] / scale - T_gt[:3, 3]))
    return rte, float(np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))))


@pytest.mark.parametrize("scale", [1000.0, 0.001], ids=["millimetres", "kilometres"])
def test_other_units_register_or_fail_honestly(reg, room_pair, scale):
    src, tgt, T = room_pair
    r = reg.register(src * scale, tgt * scale)
    if r.success:
        rte, rre = errors(r.transformation, T, scale)
        assert rte < 0.3 and rre < 15, f"confident wrong pose in units x{scale}: {rte:.2f} m, {rre:.1f} deg"
    else:
        assert r.message and np.array_equal(r.transformation, np.eye(4))


def test_a_room_in_kilometres_names_the_units(reg, room_pair):
    src, tgt, _ = room_pair
    r = reg.register(src / 1000.0, tgt / 1000.0)
    assert not r.success and "metres" in r.message


def test_duplicated_points_register_like_the_originals(light, room_pair):
    src, tgt, T = room_pair
    r = light.register(np.repeat(src, 3, axis=0), np.repeat(tgt, 2, axis=0))
    rte, rre = errors(r.transformation, T)
    assert r.success and rte < 0.3 and rre < 15


def test_strided_views_give_the_result_of_their_copies(light, room_pair):
    src, tgt, _ = room_pair
    wide = np.column_stack([src, np.ones(len(src))])[::2, :3]  # non-contiguous, stride 2 rows, 4 columns
    assert not wide.flags.c_contiguous
    a, b = light.register(wide, tgt), light.register(np.ascontiguousarray(wide), tgt)
    assert np.array_equal(a.transformation, b.transformation)


def test_a_plane_shifted_in_itself_is_recovered_or_refused(light):
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.random((4000, 2)) * 10, np.zeros(4000)])
    r = light.register(plane, plane + [1.0, 0.0, 0.0])
    if r.success:
        assert np.allclose(r.transformation[:3, 3], [1.0, 0.0, 0.0], atol=0.1)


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
    assert np.abs(back - at_origin.transformation).max() < 1e-3
    with pytest.raises(ValueError, match="source_viewpoint"):
        light.register(src, tgt, source_viewpoint=[0.0, np.nan, 0.0])
