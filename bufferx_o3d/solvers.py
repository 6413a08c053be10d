"""Final pose from the consensus inliers: Open3D RANSAC (default), KISS-Matcher, or a plain Kabsch fit."""

from __future__ import annotations

import threading
from contextlib import contextmanager
from functools import partial
from typing import Callable, Iterator, Optional

import numpy as np
import open3d as o3d

from .config import MatchingConfig
from .io import to_open3d
from .optional import require
from .transforms import transform_points

Solver = Callable[[np.ndarray, np.ndarray, float], "tuple[np.ndarray, np.ndarray]"]
"""``solver(src, tgt, distance) -> (T, inlier indices)`` on row-aligned correspondences"""

reg = o3d.pipelines.registration
_OPEN3D_LOCK = threading.Lock()


@contextmanager
def single_threaded_open3d(seed: Optional[int] = None) -> Iterator[None]:
    """Run Open3D on one thread (and seed its random generator) while holding a process-wide lock.

    Open3D's RANSAC draws from one process-wide generator, and with several OpenMP threads its result (like the
    sums of its ICP estimators) depends on their timing. The work done under this lock is small (the consensus
    inliers, ICP on a few thousand points), so one thread costs milliseconds: the same seed gives the same pose,
    also when registrations run in parallel threads.
    """
    with _OPEN3D_LOCK:
        threads = o3d.utility.get_max_threads()
        o3d.utility.set_max_threads(1)
        if seed is not None:
            o3d.utility.random.seed(int(seed))
        try:
            yield
        finally:
            o3d.utility.set_max_threads(threads)


def kabsch(src: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    """Least-squares rigid transform (4x4) taking ``src`` onto ``tgt`` (rows correspond)."""
    mu_s, mu_t = src.mean(axis=0), tgt.mean(axis=0)
    H = (src - mu_s).T @ (tgt - mu_t)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, mu_t - R @ mu_s
    return T


def solve_ransac(
    src: np.ndarray, tgt: np.ndarray, distance: float, iterations: int, confidence: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Open3D RANSAC on given correspondences (row i of src with row i of tgt).

    Returns ``(T (4x4), inlier indices)``; the inliers are those within ``distance`` under T.
    """
    corres = o3d.utility.Vector2iVector(np.repeat(np.arange(len(src), dtype=np.int32)[:, None], 2, axis=1))
    with single_threaded_open3d(seed):
        result = reg.registration_ransac_based_on_correspondence(
            to_open3d(src),
            to_open3d(tgt),
            corres,
            distance,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)],
            reg.RANSACConvergenceCriteria(iterations, confidence),
        )
    T = np.asarray(result.transformation).copy()
    return T, inliers_under(T, src, tgt, distance)


def solve_kiss_matcher(src: np.ndarray, tgt: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """KISS-Matcher's robust solver on the correspondences (``pip install kiss-matcher``).

    ``distance`` is the inlier distance, as for :func:`solve_ransac`; KISS-Matcher's resolution is a third of it
    (its noise bound follows the resolution)."""
    kiss_matcher = require("kiss_matcher", "solver 'kiss_matcher'")
    params = kiss_matcher.KISSMatcherConfig(float(distance) / 3.0)
    matcher = kiss_matcher.KISSMatcher(params)
    sol = matcher.solve(np.ascontiguousarray(src.T, dtype=np.float64), np.ascontiguousarray(tgt.T, dtype=np.float64))
    T = np.eye(4)
    T[:3, :3] = np.asarray(sol.rotation)
    T[:3, 3] = np.asarray(sol.translation).reshape(3)
    if not getattr(sol, "valid", True):
        return T, np.zeros(0, dtype=np.int64)
    return T, inliers_under(T, src, tgt, distance)


def inliers_under(T: np.ndarray, src: np.ndarray, tgt: np.ndarray, distance: float) -> np.ndarray:
    moved = transform_points(T, src)
    return np.flatnonzero(np.linalg.norm(moved - tgt, axis=1) < distance)


def solve_consensus(
    src: np.ndarray, tgt: np.ndarray, distance: float, rounds: int = 3
) -> tuple[np.ndarray, np.ndarray]:
    """Kabsch on all consensus inliers, re-fitted on those within ``distance`` a few times."""
    keep = np.arange(len(src))
    T = kabsch(src, tgt)
    for _ in range(rounds):
        inl = inliers_under(T, src, tgt, distance)
        if len(inl) < 3 or np.array_equal(inl, keep):
            break
        keep = inl
        T = kabsch(src[keep], tgt[keep])
    return T, inliers_under(T, src, tgt, distance)


def get_solver(cfg: MatchingConfig, seed: int) -> Solver:
    """The solver ``cfg.solver`` names, with its settings bound."""
    if cfg.solver == "ransac":
        return partial(solve_ransac, iterations=cfg.ransac_iterations, confidence=cfg.ransac_confidence, seed=seed)
    if cfg.solver == "kiss_matcher":
        return solve_kiss_matcher
    return solve_consensus
