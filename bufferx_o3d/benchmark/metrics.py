"""Registration error metrics: RTE, RRE, the 3DMatch RMSE criterion, and success per criteria.

Conventions: ``T_gt`` and ``T_est`` are 4x4 rigid transforms mapping the source cloud into the target frame.
RTE is the Euclidean norm of the translation error (metres), RRE the geodesic rotation angle (degrees), both as
in the paper (Sec. 5, after Yew and Lee, 3DFeat-Net). The 3DMatch criterion (Zeng et al., Choi et al.) is the
RMSE over ground-truth correspondences, approximated from the pair's 6x6 information matrix (``gt.info``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional

import numpy as np


def as_transform(T: Any, name: str = "transform") -> np.ndarray:
    """Return ``T`` as a finite 4x4 float64 rigid transform, or raise a ``ValueError`` naming the problem."""
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: contains NaN or inf")
    if not np.allclose(arr[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{name}: last row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: the upper-left 3x3 block is not a rotation matrix")
    return arr


def translation_error(T_est: Any, T_gt: Any) -> float:
    """RTE: ``||t_gt - t_est||`` in the units of the clouds (metres)."""
    a, b = as_transform(T_est, "T_est"), as_transform(T_gt, "T_gt")
    return float(np.linalg.norm(b[:3, 3] - a[:3, 3]))


def rotation_error(T_est: Any, T_gt: Any) -> float:
    """RRE: ``arccos((tr(R_est^T R_gt) - 1) / 2)`` in degrees, the cosine clipped to [-1, 1]."""
    a, b = as_transform(T_est, "T_est"), as_transform(T_gt, "T_gt")
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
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


def compute_information_matrix(points: Any) -> np.ndarray:
    """The 6x6 information matrix of correspondences at ``points`` (target frame), as in 3DMatch's ``gt.info``.

    ``sum_p J_p^T J_p`` with ``J_p = [I, -2 [p]_x]`` for the error parameters ``xi = (t, q_x, q_y, q_z)``: a small
    error transform ``(R, t)`` moves ``p`` by ``t + omega x p`` with ``omega ~ 2 q_xyz``. Its ``[0, 0]`` entry is
    the number of points.
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise ValueError(f"points: expected a non-empty (N, 3) array, got shape {P.shape}")
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    zero, one = np.zeros_like(x), np.ones_like(x)
    # Rows of J_p for every point: (N, 3, 6); -2 [p]_x = 2 * [[0, z, -y], [-z, 0, x], [y, -x, 0]].
    J = np.stack(
        [
            np.stack([one, zero, zero, zero, 2 * z, -2 * y], axis=1),
            np.stack([zero, one, zero, -2 * z, zero, 2 * x], axis=1),
            np.stack([zero, zero, one, 2 * y, -2 * x, zero], axis=1),
        ],
        axis=1,
    )
    return np.einsum("nki,nkj->ij", J, J)


def compute_rmse_3dmatch(T_est: Any, T_gt: Any, info: Any) -> float:
    """The 3DMatch RMSE (metres) of ``T_est`` from the pair's information matrix.

    ``rmse^2 = xi^T Sigma xi / Sigma[0, 0]`` with ``xi = (t, q_xyz)`` of the error transform ``T_gt @ inv(T_est)``
    (quaternion with ``w >= 0``). In 3DMatch's ``gt.log`` convention (``T_log = inv(T_gt)``) this is the official
    evaluation's ``inv(T_log_gt) @ T_log_est``, so ``gt.info`` matrices are used unchanged.
    """
    E = as_transform(T_gt, "T_gt") @ np.linalg.inv(as_transform(T_est, "T_est"))
    sigma = np.asarray(info, dtype=np.float64)
    if sigma.shape != (6, 6) or not np.isfinite(sigma).all():
        raise ValueError(f"info: expected a finite 6x6 information matrix, got shape {sigma.shape}")
    if sigma[0, 0] <= 0:
        raise ValueError(f"info: entry [0, 0] (the number of correspondences) must be positive, got {sigma[0, 0]}")
    xi = np.concatenate([E[:3, 3], quaternion_from_rotation(E[:3, :3])[1:]])
    return float(math.sqrt(max(float(xi @ sigma @ xi) / sigma[0, 0], 0.0)))


@dataclass(frozen=True)
class SuccessCriteria:
    """Per-dataset success thresholds (Table A2). A registration succeeds when every given threshold holds.

    RTE and RRE must be strictly below their thresholds (as in the official evaluation scripts); the 3DMatch RMSE
    may equal its threshold (3DMatch's ``p <= 0.2**2``).
    """

    rte: Optional[float] = None
    """translation error threshold [m]"""
    rre: Optional[float] = None
    """rotation error threshold [deg]"""
    rmse: Optional[float] = None
    """3DMatch RMSE threshold [m]; needs the pair's information matrix"""

    def __post_init__(self) -> None:
        for key in ("rte", "rre", "rmse"):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"criteria: {key} must be a positive number, got {value}")
        if self.rte is None and self.rre is None and self.rmse is None:
            raise ValueError("criteria: give at least one of rte [m], rre [deg], rmse [m]")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SuccessCriteria":
        """From a mapping such as the simulator's ``{'rte': 2.0, 'rre': 5.0}``; unknown keys raise."""
        unknown = set(d) - {"rte", "rre", "rmse"}
        if unknown:
            raise ValueError(f"criteria: unknown keys {sorted(unknown)}; use rte [m], rre [deg], rmse [m]")
        return cls(**{k: (None if v is None else float(v)) for k, v in d.items()})

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in ("rte", "rre", "rmse") if getattr(self, k) is not None}

    def describe(self) -> str:
        parts = []
        if self.rmse is not None:
            parts.append(f"RMSE <= {self.rmse:g} m")
        if self.rte is not None:
            parts.append(f"RTE < {self.rte:g} m")
        if self.rre is not None:
            parts.append(f"RRE < {self.rre:g} deg")
        return ", ".join(parts)


@dataclass(frozen=True)
class PairScore:
    """Errors of one estimate and whether it meets the criteria."""

    rte: float
    rre: float
    rmse: Optional[float]
    success: bool


def score_registration(
    T_est: Any, T_gt: Any, criteria: SuccessCriteria, info: Optional[np.ndarray] = None
) -> PairScore:
    """RTE, RRE, the 3DMatch RMSE (when ``info`` is given) and success under ``criteria``."""
    rte, rre = translation_error(T_est, T_gt), rotation_error(T_est, T_gt)
    rmse = None if info is None else compute_rmse_3dmatch(T_est, T_gt, info)
    if criteria.rmse is not None and rmse is None:
        raise ValueError("criteria need the 3DMatch RMSE, but the pair has no information matrix (gt.info)")
    ok = (
        (criteria.rte is None or rte < criteria.rte)
        and (criteria.rre is None or rre < criteria.rre)
        and (criteria.rmse is None or rmse <= criteria.rmse)
    )
    return PairScore(rte=rte, rre=rre, rmse=rmse, success=bool(ok))
