"""Rigid transforms as 4x4 numpy arrays: validation, relative poses and pose errors.

Conventions (shared with :mod:`bufferx_o3d`): ``T_target_source`` maps source points into the target
frame, ``p_target = R @ p_source + t``; a pose ``T_world_sensor`` maps sensor points into the world.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def as_transform(T: Any, name: str = "transformation", atol: float = 1e-3) -> np.ndarray:
    """Return ``T`` as a 4x4 float64 rigid transform with an exactly orthonormal rotation.

    Raises ``ValueError`` when ``T`` is not 4x4, has NaN / inf entries, a bottom row other than
    ``[0, 0, 0, 1]``, or a rotation block farther than ``atol`` from a rotation. Small numerical drift
    (products of many transforms) is projected away, since KISS-ICP's Sophus aborts the process on a
    rotation that is not orthonormal to machine precision.
    """
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name}: the bottom row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    deviation = float(np.abs(R.T @ R - np.eye(3)).max())
    if deviation > atol or np.linalg.det(R) <= 0:
        raise ValueError(
            f"{name}: the 3x3 block is not a rotation (|R^T R - I| = {deviation:.2e}, det = {np.linalg.det(R):.3f})"
        )
    U, _, Vt = np.linalg.svd(R)
    out = arr.copy()
    out[:3, :3] = U @ Vt
    return out


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (no general matrix inversion)."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def relative_pose(T_world_i: np.ndarray, T_world_j: np.ndarray) -> np.ndarray:
    """``T_i_j``: maps points of frame ``j`` into frame ``i`` (what registering j onto i estimates)."""
    return inverse(T_world_i) @ T_world_j


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply ``T`` to ``(N, 3)`` points."""
    return points @ T[:3, :3].T + T[:3, 3]


def rotation_error_deg(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Geodesic angle between the rotations of two transforms, in degrees (the paper's RRE)."""
    cos = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def translation_error(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Euclidean distance between the translations of two transforms (the paper's RTE), metres."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
