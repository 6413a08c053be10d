"""Sec. 4.1 geometric bootstrapping: voxel size from sphericity, radii from point density.

Nothing here is tuned per dataset: the voxel size follows the spread of the cloud along its
thinnest principal axis, and each scale's radius is the one at which a fixed share of the cloud's
points falls inside a ball around a typical keypoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from .config import BootstrappingConfig
from .sampling import farthest_point_sampling, random_subset, voxel_down

SCALE_NAMES = ("global", "middle", "local")


@dataclass
class PrincipalAxes:
    """PCA of a point sample: eigenvalues (descending), eigenvectors as columns, spread along v3."""

    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    spread: float

    @property
    def sphericity(self) -> float:
        return float(self.eigenvalues[2] / max(self.eigenvalues[0], 1e-30))

    @property
    def normal(self) -> np.ndarray:
        """v3, the axis of smallest variance."""
        return self.eigenvectors[:, 2]


@dataclass
class Bootstrap:
    """What geometric bootstrapping decided for a pair of clouds."""

    voxel_size: float
    radii: dict[str, float]
    sphericity: float
    spread: float
    gravity_aligned: bool
    axes: PrincipalAxes = field(repr=False)
    larger_is_source: bool = True
    larger_voxelized: np.ndarray | None = field(default=None, repr=False)
    """the larger cloud voxelized at ``voxel_size`` (computed for the radii; reused by the pipeline)"""

    def voxelized(self, source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both clouds voxelized at ``voxel_size``, reusing the one computed for the radius estimate."""
        done = {0 if self.larger_is_source else 1: self.larger_voxelized} if self.larger_voxelized is not None else {}
        src, tgt = (
            done[k] if k in done else voxel_down(cloud, self.voxel_size, voxel_order=True)
            for k, cloud in enumerate((source, target))
        )
        return src, tgt


def principal_axes(points: np.ndarray) -> PrincipalAxes:
    """PCA (Eq. 2) on ``points``; ``spread`` is max - min of the projections on v3."""
    centred = points - points.mean(axis=0)
    cov = centred.T @ centred / max(len(points) - 1, 1)
    w, v = np.linalg.eigh(cov)  # ascending
    w, v = w[::-1].copy(), v[:, ::-1].copy()
    proj = centred @ v[:, 2]
    return PrincipalAxes(eigenvalues=np.maximum(w, 0.0), eigenvectors=v, spread=float(proj.max() - proj.min()))


def voxel_size_from_sphericity(axes: PrincipalAxes, cfg: BootstrappingConfig) -> float:
    """Eq. 3 (rule 'paper') or the official code's variant (rule 'official'); see the config."""
    spheric = axes.sphericity >= cfg.tau_v
    root = float(np.sqrt(max(axes.spread, 0.0)))
    if cfg.voxel_rule == "paper":
        v = (cfg.kappa_spheric if spheric else cfg.kappa_disc) * root
    else:
        v = (cfg.official_alpha_spheric if spheric else cfg.official_alpha_disc) * root / 100.0
    return max(v, cfg.min_voxel_size)


def density_aware_radii(
    points: np.ndarray, cfg: BootstrappingConfig, rng: np.random.Generator, compute: bool = True
) -> dict[str, float]:
    """Eq. 5 for each scale: the radius at which the mean neighbour share equals tau.

    The mean share over query points of ``card(N(p_q, P, r)) / |P|`` is the share of all
    (query, point) pairs closer than ``r``, so the radius that meets a share tau exactly is the
    tau-quantile of those pairwise distances: no bisection needed. Queries are ``N_r`` farthest
    point samples (as the keypoints will be); the support is a random subset of the cloud, which
    leaves the share unbiased. Radii are truncated at ``r_max``.

    ``compute=False``: no radius (an empty dict), but the same random draws, so that what ``rng`` samples next is
    what it would have sampled after the estimate (a caller whose radius is fixed skips the estimate's cost, 90 ms
    of a 40k-point scan, and gets the keypoints it would have got).
    """
    queries = farthest_point_sampling(points, cfg.num_radius_points, rng, cfg.radius_fps_candidates, compute=compute)
    support = random_subset(points, cfg.max_radius_support, rng)
    if not compute:
        return {}
    q = torch.from_numpy(queries).float()
    s = torch.from_numpy(support).float()
    d = torch.cdist(q, s).flatten().numpy()  # N_r x support (10 M) float32 distances
    ks = [min(max(int(round(tau * (len(d) - 1))), 0), len(d) - 1) for tau in cfg.tau_radius]
    # O(n) selection of the tau-quantiles: the largest rank over all distances, then the smaller ranks among the
    # (at most tau_max share of) distances below it.
    # In place (d is this function's own): np.partition is a copy partitioned in place, 40 MB more for 10 M distances.
    top = max(ks)
    d.partition(top)
    smallest = d[: top + 1]  # smallest[top] has rank top; the ranks below it come before, unordered
    lower = sorted({k for k in ks if k < top})
    below = smallest[:top]
    if lower:
        below.partition(lower)
    r = [float(smallest[top] if k == top else below[k]) for k in ks]
    return {name: float(min(max(val, 1e-6), cfg.r_max)) for name, val in zip(SCALE_NAMES, r)}


def is_gravity_aligned(axes_p: PrincipalAxes, axes_q: PrincipalAxes, cfg: BootstrappingConfig) -> bool:
    """Both clouds are discs flat along z (LiDAR on a vehicle or robot): thin axes +-z that agree.

    The official code tests only the axes; we also require the disc shape (sphericity below
    tau_v), so that a room scanned with z up is not mistaken for a LiDAR sweep.
    """
    z = np.array([0.0, 0.0, 1.0])
    np_, nq = axes_p.normal, axes_q.normal
    return (
        axes_p.sphericity < cfg.tau_v
        and axes_q.sphericity < cfg.tau_v
        and abs(np_ @ z) > cfg.gravity_axis_dot
        and abs(nq @ z) > cfg.gravity_axis_dot
        and abs(np_ @ nq) > cfg.gravity_agreement_dot
    )


def estimate(
    source: np.ndarray,
    target: np.ndarray,
    cfg: BootstrappingConfig,
    rng: np.random.Generator | None = None,
    radii: bool = True,
) -> Bootstrap:
    """Voxel size, per-scale radii and the gravity test for a pair of clouds (Algorithm 1, step 1).

    Both clouds should be centred already (see :mod:`bufferx_o3d.pipeline`); the inputs are raw
    (not voxelized) points. ``radii=False``: no radius estimate (``Bootstrap.radii`` empty), for a caller whose
    radius is fixed; ``rng`` is left where the estimate would have left it.
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    source_larger = len(source) >= len(target)
    larger, smaller = (source, target) if source_larger else (target, source)
    n_pca = max(int(round(cfg.delta_v * len(larger))), min(len(larger), 100))
    axes = principal_axes(random_subset(larger, n_pca, rng))
    voxel = voxel_size_from_sphericity(axes, cfg)
    down = voxel_down(larger, voxel, voxel_order=True)
    radius_per_scale = density_aware_radii(down, cfg, rng, compute=radii)
    gravity = False
    if cfg.gravity_alignment:
        axes_small = principal_axes(
            random_subset(smaller, max(int(round(cfg.delta_v * len(smaller))), min(len(smaller), 100)), rng)
        )
        gravity = is_gravity_aligned(axes, axes_small, cfg)
    return Bootstrap(
        voxel_size=voxel,
        radii=radius_per_scale,
        sphericity=axes.sphericity,
        spread=axes.spread,
        gravity_aligned=gravity,
        axes=axes,
        larger_is_source=source_larger,
        larger_voxelized=down,
    )
