"""Trajectory and registration errors against ground truth."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from bufferx_o3d.solvers import kabsch

from .transforms import rotation_error_deg, translation_error


@dataclass(frozen=True)
class RegistrationError:
    """RTE (m) and RRE (deg) of an estimated ``T_target_source`` against ground truth."""

    rte: float
    rre: float

    def within(self, rte: float, rre: float) -> bool:
        """Whether both errors are under the thresholds (a 'successful' registration)."""
        return self.rte < rte and self.rre < rre


def registration_error(T_estimated: np.ndarray, T_gt: np.ndarray) -> RegistrationError:
    """RTE / RRE as in the paper: translation distance and geodesic rotation angle."""
    return RegistrationError(rte=translation_error(T_estimated, T_gt), rre=rotation_error_deg(T_estimated, T_gt))


def align_trajectories(estimated: np.ndarray, ground_truth: np.ndarray) -> np.ndarray:
    """The rigid ``T`` minimising ``sum |T @ estimated_k - gt_k|^2`` over positions (Umeyama, no scale)."""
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
        A = align_trajectories(est, gt)
        est = est @ A[:3, :3].T + A[:3, 3]
    return float(np.sqrt(np.mean(np.sum((est - gt) ** 2, axis=1))))
