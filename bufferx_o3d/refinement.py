"""Local refinement (the last step of the registration): ICP from the solver's pose on the bootstrapped voxel grid.

The solver's pose comes from FPS keypoints that two clouds never share exactly, so its precision is bounded by the
keypoint spacing. Point-to-plane (or generalized) ICP on the voxelized clouds removes that bound. Every distance it
uses comes from geometric bootstrapping: the correspondence distance shrinks geometrically from the solver's
inlier distance (the consensus threshold) to ``fine_factor`` voxels, and the fit is scored at ``fine_factor``
voxels, the distance at which :func:`bufferx_o3d.api.to_registration_result` measures Open3D's fitness.

ICP may not turn a right pose into a wrong one. The refined pose is kept only when

* it is finite and rigid, and the geometry constrains all six degrees of freedom (not a plane or a single
  surface patch, where point-to-plane ICP slides freely);
* it fits better: a larger share of the source points has a target point within ``fine_factor`` voxels
  (ties broken by the inlier RMSE);
* it stays near the unrefined pose: it moves the consensus inliers (the matched keypoints that support the pose)
  by a median of at most ``max_motion_factor`` (2) x the solver's inlier distance. Under a right pose the true
  matches lie within that distance of their partners, and under the true pose too, so the two poses differ by at
  most twice that at those keypoints; the median ignores the few consensus inliers that are wrong matches.

Otherwise the unrefined pose is kept and :attr:`Refinement.message` says why. Nothing here raises on degenerate
input: Open3D errors, missing normals and NaNs all fall back to the unrefined pose. ``docs/refinement.md`` has the
measurements behind the defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .config import RefinementConfig
from .io import to_open3d
from .sampling import eigenvectors_of, random_subset, symmetric_eigenvalues
from .solvers import single_threaded_open3d
from .transforms import make_transform, transform_points

reg = o3d.pipelines.registration


@dataclass
class Refinement:
    """The outcome of :func:`refine_pose`. ``transformation`` is the refined pose when ``accepted``, else the input."""

    transformation: np.ndarray
    accepted: bool
    fitness: float
    inlier_rmse: float
    fine_distance: float
    message: str = ""


@dataclass
class Fit:
    """Open3D's fitness (share of source points with a target point within ``distance``) and inlier RMSE."""

    fitness: float
    inlier_rmse: float

    def better_than(self, other: "Fit") -> bool:
        if self.fitness != other.fitness:
            return self.fitness > other.fitness
        return self.inlier_rmse < other.inlier_rmse


def correspondence_distances(coarse: float, fine: float, stages: int) -> list[float]:
    """``stages`` distances from ``coarse`` down to ``fine``, evenly spaced in log scale (``[fine]`` for one stage or
    when ``coarse`` is not larger)."""
    if stages == 1 or coarse <= fine:
        return [fine]
    return [float(d) for d in np.geomspace(coarse, fine, stages)]


def refine_pose(
    source: np.ndarray,
    target: np.ndarray,
    T: np.ndarray,
    voxel_size: float,
    inlier_distance: float,
    anchors: np.ndarray,
    cfg: RefinementConfig,
    rng: np.random.Generator,
) -> Refinement:
    """Refine ``T`` (source -> target) by ICP of the voxelized ``source`` onto the voxelized ``target``.

    ``voxel_size``: the bootstrapped voxel; ``inlier_distance``: the solver's inlier distance (the first, coarsest
    correspondence distance); ``anchors``: the source keypoints supporting ``T`` (the motion bound is measured on
    them). ``rng`` draws the random subsets ICP works on (``cfg.source_points``, ``cfg.target_points``). With
    ``cfg.method == "none"`` nothing is computed.
    """
    fine = cfg.fine_factor * voxel_size
    if cfg.method == "none":
        return Refinement(T, False, float("nan"), float("nan"), fine, message="refinement off")
    src = random_subset(source, cfg.source_points, rng)
    before = Fit(0.0, 0.0)  # what is reported if scoring itself fails
    try:
        tgt = Surface(random_subset(target, cfg.target_points, rng), cfg.normal_neighbors, cfg.min_planarity)
        before = tgt.fit(src, T, fine)
        if before.fitness == 0.0:
            return _keep(
                T,
                before,
                fine,
                f"refinement skipped: no source point within {fine:.3g} of the target under the solver's pose",
            )
        src_surface = (
            Surface(random_subset(source, cfg.target_points, rng), cfg.normal_neighbors, cfg.min_planarity)
            if cfg.method == "generalized_icp"
            else None
        )
        T_icp, problem = coarse_to_fine_icp(
            src,
            tgt,
            T,
            correspondence_distances(inlier_distance, fine, cfg.stages),
            source_surface=src_surface,
            max_iterations=cfg.max_iterations,
            convergence=cfg.convergence,
        )
        if not problem:
            problem = tgt.degeneracy(src, T_icp, fine)
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as err:  # Open3D's errors are RuntimeErrors
        return _keep(T, before, fine, f"refinement failed ({err}); the solver's pose is kept")
    if problem:
        return _keep(T, before, fine, f"refinement rejected: {problem}; the solver's pose is kept")
    if not _is_rigid(T_icp):
        return _keep(
            T,
            before,
            fine,
            "refinement rejected: ICP returned a non-rigid or non-finite transform; the solver's pose is kept",
        )
    after = tgt.fit(src, T_icp, fine)
    if not after.better_than(before):
        return _keep(
            T,
            before,
            fine,
            f"refinement rejected: fitness {after.fitness:.3f} (RMSE "
            f"{after.inlier_rmse:.3g}) is not better than the solver's {before.fitness:.3f} "
            f"({before.inlier_rmse:.3g}); the solver's pose is kept",
        )
    bound = cfg.max_motion_factor * inlier_distance
    if len(anchors):
        moved = float(
            np.median(np.linalg.norm(transform_points(T_icp, anchors) - transform_points(T, anchors), axis=1))
        )
        if moved > bound:
            return _keep(
                T,
                before,
                fine,
                f"refinement rejected: it moves the consensus inliers by {moved:.3g} (median), "
                f"more than the bound {bound:.3g} ({cfg.max_motion_factor:g} x the solver's inlier distance); "
                "the solver's pose is kept",
            )
    return Refinement(T_icp, True, after.fitness, after.inlier_rmse, fine)


class Surface:
    """A voxelized cloud with one Open3D nearest-neighbour index and surface normals computed on demand (the
    smallest principal axis of each point's ``k`` nearest neighbours, as Open3D estimates normals), so that ICP
    pays for the normals of the points it touches only."""

    def __init__(self, points: np.ndarray, k: int, min_planarity: float):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.k = int(min(k, len(points)))
        self.min_planarity = float(min_planarity)
        self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(self.points))
        if not self._nns.knn_index():
            raise RuntimeError("Open3D could not build a nearest-neighbour index")
        self._normals = np.zeros_like(self.points)
        self._known = np.zeros(len(self.points), dtype=bool)
        self._valid = np.zeros(len(self.points), dtype=bool)

    def nearest(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index of and distance to the nearest point of each query."""
        idx, d2 = self._nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(queries, dtype=np.float64)), 1)
        return idx.numpy().reshape(-1).astype(np.int64), np.sqrt(d2.numpy().reshape(-1))

    def normals(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit normals of the points ``idx`` and whether each is valid: a neighbourhood that is not a surface (a
        line such as a LiDAR ring, or a blob) has planarity (l2 - l3) / l1 below ``min_planarity`` and no normal to
        trust, and ICP pairs on such points would pull scans together along the sensor's own scan pattern."""
        todo = np.unique(idx[~self._known[idx]])
        if len(todo):
            nb, _ = self._nns.knn_search(o3d.core.Tensor(self.points[todo]), self.k)
            hood = self.points[nb.numpy()]
            hood = hood - hood.mean(axis=1, keepdims=True)
            scatter = hood.transpose(0, 2, 1) @ hood
            vals = symmetric_eigenvalues(scatter)  # closed form, ascending: ~10x faster than a batched eigh
            self._normals[todo] = eigenvectors_of(scatter, vals[:, 0])
            self._valid[todo] = (vals[:, 1] - vals[:, 0]) > self.min_planarity * np.maximum(vals[:, 2], 1e-300)
            self._known[todo] = True
        return self._normals[idx], self._valid[idx]

    def fit(self, source: np.ndarray, T: np.ndarray, distance: float) -> Fit:
        """Open3D's fitness and inlier RMSE of ``source`` under ``T`` at ``distance``."""
        _, d = self.nearest(transform_points(T, source))
        inl = d < distance
        return Fit(float(inl.mean()), float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else 0.0)

    def degeneracy(self, source: np.ndarray, T: np.ndarray, distance: float) -> str:
        """'' when the correspondences within ``distance`` constrain all six degrees of freedom of point-to-plane
        ICP, else why not. Its Gauss-Newton matrix is the sum of J^T J with J = [p x n, n]; a plane (or any single
        flat patch) leaves three eigenvalues at zero. Points are taken relative to their centroid and in units of
        their spread, so the test does not depend on the cloud's scale."""
        moved = transform_points(T, source)
        idx, d = self.nearest(moved)
        inl = np.flatnonzero(d < distance)
        n, valid = self.normals(idx[inl])
        if valid.sum() < 6:
            return f"fewer than 6 source points within {distance:.3g} of a target surface with a valid normal"
        p = moved[inl[valid]] - moved[inl[valid]].mean(axis=0)
        p /= max(float(np.sqrt((p * p).sum(axis=1).mean())), 1e-12)
        n = n[valid]
        J = np.hstack([np.cross(p, n), n])
        ev = np.linalg.eigvalsh(J.T @ J)
        if not np.all(np.isfinite(ev)) or ev[0] <= 1e-6 * ev[-1]:
            return "the geometry does not constrain all six degrees of freedom (a plane or a single surface)"
        return ""


def _keep(T: np.ndarray, fit: Fit, fine: float, message: str) -> Refinement:
    return Refinement(T, False, fit.fitness, fit.inlier_rmse, fine, message=message)


def _is_rigid(T: np.ndarray) -> bool:
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0)


GICP_EPSILON = reg.TransformationEstimationForGeneralizedICP().epsilon
"""the plane covariances' variance along the normal (Open3D's default, 1e-3)"""


def generalized_icp_step(
    source: np.ndarray,
    target: np.ndarray,
    source_normals: np.ndarray,
    target_normals: np.ndarray,
    epsilon: float = GICP_EPSILON,
) -> np.ndarray:
    """One Gauss-Newton step of generalized ICP for the pairs ``source[k] -> target[k]`` with plane-like covariances
    (variance 1 in the surface, ``epsilon`` along each point's unit normal; ``source_normals`` in the frame of
    ``source``): the 4x4 update that Open3D's ``TransformationEstimationForGeneralizedICP.compute_transformation``
    returns for them (L2 kernel; identity where the system cannot be solved), computed in numpy.

    Open3D weighs each residual ``d = p - q`` by ``W = (C_p + C_q)^(-1/2)`` and sums ``(W J)^T (W J)`` and
    ``(W J)^T (W d)`` with ``J = [-[p]x, I]``; since ``W^T W = (C_p + C_q)^(-1)``, the same sums come from the
    closed-form inverse of each symmetric 3x3 ``C_p + C_q``, with no matrix square root and no Open3D matrices to
    build (on 30k pairs the conversion of the covariances alone took longer than the step)."""
    ns, nt = np.asarray(source_normals, dtype=np.float64), np.asarray(target_normals, dtype=np.float64)
    m = (1.0 - float(epsilon)) * (ns[:, :, None] * ns[:, None, :] + nt[:, :, None] * nt[:, None, :])
    a, b, c = 2.0 - m[:, 0, 0], -m[:, 0, 1], -m[:, 0, 2]
    d, e, f = 2.0 - m[:, 1, 1], -m[:, 1, 2], 2.0 - m[:, 2, 2]
    inv = np.empty_like(m)  # adjugate / determinant of the symmetric positive definite [[a b c] [b d e] [c e f]]
    inv[:, 0, 0], inv[:, 0, 1], inv[:, 0, 2] = d * f - e * e, c * e - b * f, b * e - c * d
    inv[:, 1, 1], inv[:, 1, 2], inv[:, 2, 2] = a * f - c * c, b * c - a * e, a * d - b * b
    inv[:, 1, 0], inv[:, 2, 0], inv[:, 2, 1] = inv[:, 0, 1], inv[:, 0, 2], inv[:, 1, 2]
    inv /= (a * inv[:, 0, 0] + b * inv[:, 0, 1] + c * inv[:, 0, 2])[:, None, None]
    p = np.asarray(source, dtype=np.float64)
    jac = np.zeros((len(p), 3, 6))
    jac[:, 0, 1], jac[:, 0, 2] = p[:, 2], -p[:, 1]  # -[p]x: d(R p)/d(omega) for a small rotation omega
    jac[:, 1, 0], jac[:, 1, 2] = -p[:, 2], p[:, 0]
    jac[:, 2, 0], jac[:, 2, 1] = p[:, 1], -p[:, 0]
    jac[:, 0, 3] = jac[:, 1, 4] = jac[:, 2, 5] = 1.0
    weighted = np.einsum("nkl,nlj->nkj", inv, jac)
    jtj = np.einsum("nki,nkj->ij", jac, weighted)
    jtr = np.einsum("nki,nk->i", weighted, p - np.asarray(target, dtype=np.float64))
    try:
        x = np.linalg.solve(jtj, -jtr)
    except np.linalg.LinAlgError:
        return np.eye(4)
    if not np.all(np.isfinite(x)):
        return np.eye(4)
    return _vector6_to_transform(x)


def _vector6_to_transform(x: np.ndarray) -> np.ndarray:
    """Open3D's ``TransformVector6dToMatrix4d``: rotation Rz(x2) Ry(x1) Rx(x0), translation x[3:]."""
    ca, sa, cb, sb, cg, sg = np.cos(x[0]), np.sin(x[0]), np.cos(x[1]), np.sin(x[1]), np.cos(x[2]), np.sin(x[2])
    R = np.array(
        [
            [cg * cb, cg * sb * sa - sg * ca, cg * sb * ca + sg * sa],
            [sg * cb, sg * sb * sa + cg * ca, sg * sb * ca - cg * sa],
            [-sb, cb * sa, cb * ca],
        ]
    )
    return make_transform(R, x[3:6])


def coarse_to_fine_icp(
    src: np.ndarray,
    tgt: Surface,
    T: np.ndarray,
    distances: list[float],
    source_surface: "Surface | None" = None,
    max_iterations: int = 20,
    convergence: float = 0.05,
) -> tuple[np.ndarray, str]:
    """Coarse-to-fine ICP of the points ``src`` onto ``tgt`` from ``T``, one stage per correspondence distance.

    Nearest neighbours come from the target's one index; each step is Open3D's point-to-plane estimation on the
    correspondences within the stage's distance, or generalized ICP's when ``source_surface`` (a :class:`Surface`
    of the source cloud, for its normals) is given. A stage ends after ``max_iterations`` steps or once a step moves
    no point by more than ``convergence`` x its distance. Returns ``(T, problem)``: ``problem`` is '' or why ICP
    stopped early (too few correspondences on valid surfaces), with ``T`` the pose reached by then. The acceptance
    tests of :func:`refine_pose` are not applied here.
    """
    gicp = source_surface is not None
    point_to_plane = None if gicp else reg.TransformationEstimationPointToPlane()
    if gicp:
        src_normals, src_valid = source_surface.normals(source_surface.nearest(src)[0])
    for distance in distances:
        for _ in range(max_iterations):
            moved = transform_points(T, src)
            idx, d = tgt.nearest(moved)
            near = np.flatnonzero(d < distance)
            n_t, valid = tgt.normals(idx[near])
            if gicp:
                valid &= src_valid[near]
            keep, n_t = near[valid], n_t[valid]
            if len(keep) < 6:
                return T, (f"fewer than 6 correspondences within {distance:.3g} on surfaces with valid normals")
            if gicp:
                step = generalized_icp_step(moved[keep], tgt.points[idx[keep]], src_normals[keep] @ T[:3, :3].T, n_t)
            else:
                source, target = to_open3d(moved[keep]), to_open3d(tgt.points[idx[keep]])
                target.normals = o3d.utility.Vector3dVector(n_t)
                pairs = np.repeat(np.arange(len(keep), dtype=np.int32)[:, None], 2, axis=1)
                with single_threaded_open3d():  # Open3D's multi-threaded sums would vary the pose in the last bits
                    step = np.asarray(
                        point_to_plane.compute_transformation(source, target, o3d.utility.Vector2iVector(pairs))
                    )
            T = step @ T
            if _converged(step, convergence * distance, moved[keep]):
                break
    return T, ""


def _converged(step: np.ndarray, tolerance: float, points: np.ndarray) -> bool:
    """The step moves no point of the cloud's extent by more than ``tolerance``."""
    if not np.all(np.isfinite(step)):
        return True
    radius = float(np.abs(points - points.mean(axis=0)).max()) if len(points) else 0.0
    angle = float(np.arccos(np.clip((np.trace(step[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)))
    return float(np.linalg.norm(step[:3, 3])) + angle * radius <= tolerance
