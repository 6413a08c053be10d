"""Rigid transforms as 4x4 numpy arrays: validation, composition, applying them, and pose errors.

One frame convention for the whole project (the core, the simulator, the datasets, the benchmark and the
pipelines):

* ``T_b_a`` maps points of frame ``a`` into frame ``b``: ``p_b = R @ p_a + t``, i.e. for ``(N, 3)`` rows
  ``P_b = transform_points(T_b_a, P_a) = P_a @ R.T + t``.
* A registration of ``source`` onto ``target`` estimates ``T_target_source`` (Open3D's
  ``RegistrationResult.transformation``; a pair's ground truth ``T_gt``).
* A pose ``T_world_sensor`` maps sensor points into the world, so two poses give
  ``relative_pose(T_world_source, T_world_target) = inv(T_world_target) @ T_world_source = T_target_source``.

This module depends on numpy only, so that every part of the project can import it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

ROTATION_ATOL = 1e-3
"""how far ``R^T R`` may be from the identity before a 3x3 block is not a rotation: loose enough for products of
many transforms and for ground-truth files printed with a few digits, tight enough to catch a wrong matrix"""


def as_transform(T: Any, name: str = "transformation", atol: float = ROTATION_ATOL) -> np.ndarray:
    """Return ``T`` as a 4x4 float64 rigid transform with an exactly orthonormal rotation.

    Raises ``ValueError`` naming ``name`` when ``T`` is not 4x4, has NaN / inf entries, a bottom row other than
    ``[0, 0, 0, 1]``, or a rotation block farther than ``atol`` from a rotation. The small drift it accepts is
    projected away (the nearest rotation by SVD), since KISS-ICP's Sophus aborts the process on a rotation that
    is not orthonormal to machine precision.
    """
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{name}: the bottom row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    deviation = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if deviation > atol or det <= 0:
        raise ValueError(f"{name}: the 3x3 block is not a rotation (|R^T R - I| = {deviation:.2e}, det = {det:.3f})")
    U, _, Vt = np.linalg.svd(R)
    out = arr.copy()
    out[:3, :3] = U @ Vt
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def make_transform(R: Any = None, t: Any = None) -> np.ndarray:
    """The 4x4 transform of a 3x3 rotation ``R`` (default identity) and a translation ``t`` (default zero)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=np.float64)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def inverse(T: Any) -> np.ndarray:
    """Inverse of a rigid transform (``T_a_b`` from ``T_b_a``; no general matrix inversion)."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def relative_pose(T_world_source: Any, T_world_target: Any) -> np.ndarray:
    """``T_target_source = inv(T_world_target) @ T_world_source``: what registering the scan taken at
    ``T_world_source`` onto the scan taken at ``T_world_target`` estimates (a pair's ``T_gt``)."""
    return inverse(T_world_target) @ np.asarray(T_world_source, dtype=np.float64)


def transform_points(T: Any, points: Any) -> np.ndarray:
    """``(N, 3)`` points mapped by ``T``: ``points @ R.T + t``."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def perturb(T: Any, translation: float, degrees: float, rng: np.random.Generator) -> np.ndarray:
    """``T`` followed by a rotation of ``degrees`` about a random axis through the origin and a shift of
    ``translation`` in a random direction (the axis is drawn first, then the direction): a start pose with a known
    error for refinement tests and benchmarks."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = np.radians(degrees)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    direction = rng.normal(size=3)
    D = make_transform(
        np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K, translation * direction / np.linalg.norm(direction)
    )
    return D @ np.asarray(T, dtype=np.float64)


def rotation_z(yaw: float) -> np.ndarray:
    """The rotation by ``yaw`` radians about the z axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_about(axis: Any, angle: float) -> np.ndarray:
    """The rotation by ``angle`` radians about ``axis`` (any length but zero; Rodrigues' formula)."""
    u = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(u))
    if not norm > 0:
        raise ValueError(f"a rotation axis needs a direction, got {u}")
    W = _hat(u / norm)
    return np.eye(3) + np.sin(angle) * W + (1.0 - np.cos(angle)) * (W @ W)


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """SO(3)'s left Jacobian at the rotation vector ``w``: ``exp`` of a twist (w, v) moves by ``J(w) v``."""
    theta, W = float(np.linalg.norm(w)), _hat(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * W
    return np.eye(3) + (1.0 - np.cos(theta)) / theta**2 * W + (theta - np.sin(theta)) / theta**3 * (W @ W)


def motion_twist(T: Any) -> tuple[np.ndarray, np.ndarray]:
    """``log(T)`` on SE(3) as ``(w, v)``: the rotation vector and the translational part of the twist whose
    exponential is ``T`` (rotation under 180 degrees)."""
    M = as_transform(T, name="motion")
    R = M[:3, :3]
    theta = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    if theta < 1e-8:
        w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    else:
        w = theta / (2.0 * np.sin(theta)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w, np.linalg.solve(_left_jacobian(w), M[:3, 3])


def move_by_powers(points: Any, T: Any, fractions: np.ndarray) -> np.ndarray:
    """Each of ``points`` moved by ``T`` to its own power ``fractions[i]`` (:func:`motion_power` per point, in closed
    form: the points of a sweep each moved by its share of the sweep's motion)."""
    pts = np.asarray(points, dtype=np.float64)
    s = np.asarray(fractions, dtype=np.float64).reshape(-1, 1)
    w, v = motion_twist(T)
    theta = float(np.linalg.norm(w))
    W = _hat(w)
    if theta < 1e-8:  # the series of the coefficients below
        sin_c, cos_c, rest_c = s, s**2 / 2.0, s**3 / 6.0
    else:
        a = s * theta
        sin_c, cos_c, rest_c = np.sin(a) / theta, (1.0 - np.cos(a)) / theta**2, (a - np.sin(a)) / theta**3
    Wp = pts @ W.T
    rotated = pts + sin_c * Wp + cos_c * (Wp @ W.T)
    Wv = W @ v
    return rotated + s * v + cos_c * Wv + rest_c * (W @ Wv)


def motion_power(T: Any, fraction: float) -> np.ndarray:
    """``T`` to the power ``fraction`` on SE(3): ``exp(fraction * log(T))``, the same screw motion a fraction of the
    way (0: the identity, 1: ``T``, -1: its inverse). For a rigid motion whose rotation is under 180 degrees."""
    w, v = motion_twist(T)
    w, v = fraction * w, fraction * v
    theta = float(np.linalg.norm(w))
    Rf = np.eye(3) + _hat(w) if theta < 1e-8 else rotation_about(w, theta)
    return make_transform(Rf, _left_jacobian(w) @ v)


def rotation_angle(R: Any) -> float:
    """The angle of a rotation matrix in degrees, ``arccos((tr(R) - 1) / 2)`` with the cosine clipped to [-1, 1]."""
    cos = (np.trace(np.asarray(R, dtype=np.float64)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def rotation_error(T_est: Any, T_gt: Any) -> float:
    """RRE in degrees: the geodesic angle ``arccos((tr(R_est^T R_gt) - 1) / 2)`` between the two rotations (the
    paper's Sec. 5, after 3DFeat-Net). Both arguments are validated with :func:`as_transform`."""
    a, b = as_transform(T_est, "T_est"), as_transform(T_gt, "T_gt")
    return rotation_angle(a[:3, :3].T @ b[:3, :3])


def translation_error(T_est: Any, T_gt: Any) -> float:
    """RTE: ``||t_gt - t_est||`` in the units of the clouds (metres)."""
    a, b = as_transform(T_est, "T_est"), as_transform(T_gt, "T_gt")
    return float(np.linalg.norm(b[:3, 3] - a[:3, 3]))


def quaternion_from_rotation(R: Any) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix with ``w >= 0`` (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    diag = np.array([tr, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(diag))
    if k == 0:
        w = 0.5 * math.sqrt(1.0 + tr)
        q = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    else:
        i, j, m = k - 1, k % 3, (k + 1) % 3
        s = 0.5 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[m, m], 0.0))
        q = np.empty(4)
        q[0] = (R[m, j] - R[j, m]) / (4 * s)
        q[1 + i] = s
        q[1 + j] = (R[j, i] + R[i, j]) / (4 * s)
        q[1 + m] = (R[m, i] + R[i, m]) / (4 * s)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def rotation_from_quaternion(q: Any) -> np.ndarray:
    """The rotation matrix of a quaternion ``(w, x, y, z)`` (normalized first; the inverse of
    :func:`quaternion_from_rotation`)."""
    q = np.asarray(q, dtype=np.float64).reshape(4)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {q.tolist()} has no direction (norm {n})")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
