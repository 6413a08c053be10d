"""Registration errors and success: RTE / RRE, the 3DMatch RMSE criterion, per-dataset success criteria, and the
trajectory error (ATE).

Conventions (:mod:`bufferx_o3d.transforms`): ``T_gt`` and ``T_est`` map the source cloud into the target frame.
RTE is the Euclidean norm of the translation error (metres), RRE the geodesic rotation angle (degrees), both as
in the paper (Sec. 5, after Yew and Lee, 3DFeat-Net). The 3DMatch criterion (Zeng et al., Choi et al.) is the
RMSE over ground-truth correspondences, approximated from the pair's 6x6 information matrix (``gt.info``).
The simulator, the datasets, the benchmark and the pipelines all score with this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from .transforms import (
    as_transform,
    inverse,
    quaternion_from_rotation,
    rotation_error,
    transform_points,
    translation_error,
)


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
    E = as_transform(T_gt, "T_gt") @ inverse(as_transform(T_est, "T_est"))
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


@dataclass(frozen=True)
class RegistrationError:
    """RTE (m) and RRE (deg) of an estimated ``T_target_source`` against ground truth."""

    rte: float
    rre: float

    def within(self, rte: float, rre: float) -> bool:
        """Whether both errors are under the thresholds (a 'successful' registration)."""
        return self.rte < rte and self.rre < rre


def registration_error(T_estimated: Any, T_gt: Any) -> RegistrationError:
    """RTE / RRE as in the paper: translation distance and geodesic rotation angle."""
    return RegistrationError(rte=translation_error(T_estimated, T_gt), rre=rotation_error(T_estimated, T_gt))


CLOSURE_RTE_M = 0.5
"""How far [m] a loop closure's relative pose may be from the true one and still count as right."""
CLOSURE_RRE_DEG = 2.0
"""How far [deg] a loop closure's relative rotation may be from the true one and still count as right."""


def closure_is_right(
    T_est: Any, T_true: Any, max_translation: float = CLOSURE_RTE_M, max_rotation_deg: float = CLOSURE_RRE_DEG
) -> bool:
    """Whether a loop closure's relative pose ``T_est`` is right: within ``max_translation`` m and
    ``max_rotation_deg`` deg of the ground truth's ``T_true`` (both ``T_target_source``, e.g. from
    :func:`~bufferx_o3d.transforms.relative_pose`). The one definition the benchmarks and tests count right and
    wrong closures by (0.5 m / 2 deg by default)."""
    return registration_error(T_est, T_true).within(max_translation, max_rotation_deg)


def align_trajectories(estimated: np.ndarray, ground_truth: np.ndarray) -> np.ndarray:
    """The rigid ``T`` minimising ``sum |T @ estimated_k - gt_k|^2`` over positions (Umeyama, no scale)."""
    from .solvers import kabsch  # the core's one Kabsch/Umeyama solver

    return kabsch(np.asarray(estimated, dtype=np.float64), np.asarray(ground_truth, dtype=np.float64))


def absolute_trajectory_error(
    estimated_poses: Sequence[np.ndarray], gt_poses: Sequence[np.ndarray], align: bool = True
) -> float:
    """RMSE of sensor positions (m) after a rigid alignment of the whole trajectory (ATE).

    With ``align=False`` the trajectories are compared in their given frames (use it when both
    already share a frame, e.g. both start at the identity).
    """
    if len(estimated_poses) != len(gt_poses):
        raise ValueError(f"trajectories differ in length: {len(estimated_poses)} vs {len(gt_poses)} poses")
    if len(estimated_poses) == 0:
        raise ValueError("trajectories are empty")
    est = np.array([np.asarray(T)[:3, 3] for T in estimated_poses])
    gt = np.array([np.asarray(T)[:3, 3] for T in gt_poses])
    if align and len(est) >= 3:
        est = transform_points(align_trajectories(est, gt), est)
    return float(np.sqrt(np.mean(np.sum((est - gt) ** 2, axis=1))))
