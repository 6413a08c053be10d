"""RTE, RRE and the 3DMatch RMSE criterion against values worked out by hand on known transforms."""

import math

import numpy as np
import pytest

from bufferx_o3d.metrics import SuccessCriteria, compute_information_matrix, compute_rmse_3dmatch, score_registration
from bufferx_o3d.transforms import (
    make_transform,
    quaternion_from_rotation,
    rotation_error,
    transform_points,
    translation_error,
)


def rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def transform(R=np.eye(3), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def test_rte_is_the_translation_difference_norm():
    # (3, 4, 12) has norm 13 exactly.
    assert translation_error(transform(t=(1, 2, 3)), transform(t=(4, 6, 15))) == pytest.approx(13.0)


def test_rre_is_the_geodesic_angle_in_degrees():
    assert rotation_error(transform(rot_z(10)), transform(rot_z(-20))) == pytest.approx(30.0)
    # 180 deg: the cosine reaches -1 exactly; rounding must not produce NaN.
    assert rotation_error(transform(rot_z(90)), transform(rot_z(-90))) == pytest.approx(180.0)
    assert rotation_error(transform(), transform()) == 0.0


def test_rre_clips_a_cosine_pushed_past_one_by_rounding():
    R = rot_z(1e-9)
    assert rotation_error(transform(R), transform()) == pytest.approx(0.0, abs=1e-6)


def test_quaternion_of_known_rotations():
    # 90 deg about z: (cos 45, 0, 0, sin 45).
    np.testing.assert_allclose(quaternion_from_rotation(rot_z(90)), [math.sqrt(0.5), 0, 0, math.sqrt(0.5)], atol=1e-12)
    # 180 deg about x: w = 0, the branch where the trace formula divides by zero.
    np.testing.assert_allclose(quaternion_from_rotation(np.diag([1.0, -1.0, -1.0])), [0, 1, 0, 0], atol=1e-12)


def test_information_matrix_counts_points_and_has_the_cross_terms():
    info = compute_information_matrix(np.array([[1.0, 2.0, 3.0]]))
    assert info[0, 0] == 1.0 and info[1, 1] == 1.0
    # x-translation against the y quaternion component: J row x = [1, 0, 0, 0, 2z, -2y].
    assert info[0, 4] == pytest.approx(2 * 3.0) and info[0, 5] == pytest.approx(-2 * 2.0)


def test_rmse_of_a_pure_translation_is_its_length():
    info = compute_information_matrix(np.random.default_rng(0).normal(size=(50, 3)))
    # T_est is off by (0.1, 0.2, 0.2): the error transform is the inverse shift, RMSE 0.3 exactly.
    assert compute_rmse_3dmatch(transform(t=(0.1, 0.2, 0.2)), transform(), info) == pytest.approx(0.3)


def test_rmse_of_a_yaw_error_on_a_ring_is_the_chord():
    # Points on the unit circle around z move by the chord 2 sin(theta / 2) under a yaw error theta.
    ring = np.array([[1.0, 0, 0], [0, 1.0, 0], [-1.0, 0, 0], [0, -1.0, 0]])
    info = compute_information_matrix(ring)
    for theta in (10.0, 12.0):
        expected = 2 * math.sin(math.radians(theta) / 2)
        assert compute_rmse_3dmatch(transform(rot_z(theta)), transform(), info) == pytest.approx(expected)
    crit = SuccessCriteria(rmse=0.2)
    # 10 deg -> 0.1743 m passes the 0.2 m criterion, 12 deg -> 0.2091 m fails.
    assert score_registration(transform(rot_z(10)), transform(), crit, info).success
    assert not score_registration(transform(rot_z(12)), transform(), crit, info).success


def test_rmse_matches_the_pointwise_rmse_for_small_errors():
    rng = np.random.default_rng(1)
    src = rng.uniform(-1.5, 1.5, size=(300, 3))
    T_gt = transform(rot_z(30), (0.5, -0.2, 0.1))
    target_pts = transform_points(T_gt, src)
    info = compute_information_matrix(target_pts)
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    a = math.radians(1.5)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    dR = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
    T_est = transform(dR, (0.02, 0.01, -0.03)) @ T_gt
    moved_est = transform_points(T_est, src)
    direct = math.sqrt(np.mean(np.sum((moved_est - target_pts) ** 2, axis=1)))
    assert compute_rmse_3dmatch(T_est, T_gt, info) == pytest.approx(direct, rel=0.02)


def test_score_needs_every_threshold():
    crit = SuccessCriteria(rte=2.0, rre=5.0)
    assert score_registration(transform(rot_z(4.9), (1.9, 0, 0)), transform(), crit).success
    assert not score_registration(transform(rot_z(5.1), (0.1, 0, 0)), transform(), crit).success
    assert not score_registration(transform(t=(2.0, 0, 0)), transform(), crit).success  # strict, as in the paper code


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="4x4"):
        translation_error(np.eye(3), np.eye(4))
    with pytest.raises(ValueError, match="rotation"):
        rotation_error(np.diag([1.0, 1.0, -1.0, 1.0]), np.eye(4))
    with pytest.raises(ValueError, match="NaN"):
        rotation_error(np.full((4, 4), np.nan), np.eye(4))
    with pytest.raises(ValueError, match="information matrix"):
        score_registration(np.eye(4), np.eye(4), SuccessCriteria(rmse=0.2))
    with pytest.raises(ValueError, match="6x6"):
        compute_rmse_3dmatch(np.eye(4), np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="at least one"):
        SuccessCriteria()
    with pytest.raises(ValueError, match="positive"):
        SuccessCriteria(rte=-1.0)
    with pytest.raises(ValueError, match="unknown keys"):
        SuccessCriteria.from_dict({"rte": 2.0, "angle": 5.0})


def test_a_closure_is_right_within_half_a_metre_and_two_degrees():
    from bufferx_o3d.metrics import closure_is_right

    truth = transform(rot_z(30), (4.0, -2.0, 0.5))
    assert closure_is_right(truth @ transform(rot_z(1.9), (0.3, 0.0, 0.0)), truth)
    assert not closure_is_right(truth @ transform(t=(0.51, 0.0, 0.0)), truth)  # too far
    assert not closure_is_right(truth @ transform(rot_z(2.1)), truth)  # turned too much
    assert closure_is_right(truth @ transform(t=(0.9, 0.0, 0.0)), truth, max_translation=1.0)


def test_a_motion_to_a_power_is_the_same_screw_motion_a_share_of_the_way():
    from bufferx_o3d.transforms import motion_power, move_by_powers

    rng = np.random.default_rng(3)
    for angle in (0.0, 1e-10, 0.3, 2.5):  # radians, up to near a half turn
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
        T = make_transform(R, rng.normal(size=3))
        half = motion_power(T, 0.5)
        assert np.allclose(half @ half, T, atol=1e-12)
        assert np.allclose(motion_power(T, 1.0), T, atol=1e-12)
        assert np.allclose(motion_power(T, -1.0) @ T, np.eye(4), atol=1e-12)
        assert np.allclose(motion_power(T, 0.0), np.eye(4))
        assert rotation_error(motion_power(T, 0.2), np.eye(4)) == pytest.approx(np.degrees(0.2 * angle), abs=1e-6)
        points, shares = rng.normal(size=(50, 3)), rng.uniform(-1.0, 1.0, 50)  # each point by its own share
        moved = np.array([motion_power(T, f)[:3, :3] @ p + motion_power(T, f)[:3, 3] for p, f in zip(points, shares)])
        assert np.allclose(move_by_powers(points, T, shares), moved, atol=1e-12)
