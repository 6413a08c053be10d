"""Coarse-to-fine keypoint budget inside a scale: the hierarchical inlier search (Sec. 4.3) on a few hundred
keypoints first, more only while the cross-scale consensus is not decisive.

The descriptor network takes about 95% of a registration's arithmetic, in proportion to the patches
(docs/results/stage-costs.md), and most pairs are decided by far fewer than N_FPS keypoints per scale. Each scale
therefore runs one farthest point sampling that resumes (:class:`~bufferx_o3d.sampling.FarthestPointSampler`:
every prefix of its picks is a farthest point sample of its own size) and describes a growing prefix of them: ``initial``, ``growth`` times as
many, ..., all N_FPS. After each step the scale's mutual matches and the consensus over all scales so far are
recomputed; once the consensus is decisive the scale stops growing. Decisive means two things: the consensus holds
``decisive_inliers`` inliers, and its winner leads the best far hypothesis by the support margin the success flag
asks for (``decisive_margin``, by default the value of ``ambiguity.min_margin``; :func:`consensus_margin`). Inliers alone are not
enough: in a scene that repeats itself (a corridor of identical doors) a few hundred keypoints can give 30 inliers
to a pose one door off while its rival one door further is still nearly as strong. Descriptors are computed once per
keypoint; a hard pair ends where the reference path does, with all N_FPS keypoints of every scale.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch

from .ambiguity import runner_up_support
from .bootstrapping import Bootstrap
from .config import BufferXConfig, KeypointBudgetConfig
from .patch_embedder import extract_patches
from .sampling import FarthestPointSampler, RadiusIndex, keypoint_spacing
from .scale_features import ScaleFeatures
from .solvers import solve_consensus
from .timing import timed


def budget_levels(total: int, budget: KeypointBudgetConfig) -> list[int]:
    """The keypoint counts a scale goes through: ``initial``, x ``growth``, ..., ``total``; a step that would add
    less than half a growth step before ``total`` is merged into it ([300, 600, 1250] for 1250, not [..., 1200,
    1250]). ``[total]`` without a budget or when ``initial >= total``."""
    if budget.initial is None or budget.initial >= total:
        return [total]
    levels = [int(budget.initial)]
    while True:
        nxt = int(math.ceil(levels[-1] * budget.growth))
        if nxt >= total or total - nxt < 0.5 * (budget.growth - 1) * nxt:
            break
        levels.append(nxt)
    return levels + [total]


class GrowingFeatures:
    """One cloud at one scale: its N_FPS keypoints in FPS order and the features of a growing prefix of them."""

    def __init__(
        self,
        engine: Any,
        cloud: "VoxelizedCloud",
        radius: float,
        scale: str,
        rng: np.random.Generator,
        gravity_aligned: bool,
    ):
        self.engine, self.cloud, self.radius, self.scale = engine, cloud, radius, scale
        self.rng, self.gravity_aligned = rng, gravity_aligned
        p = engine.config.patch
        self.sampler = FarthestPointSampler(cloud.points, p.num_keypoints, rng, p.fps_candidates)
        self.total = min(p.num_keypoints, len(self.sampler.points))
        self.features: ScaleFeatures | None = None

    @property
    def complete(self) -> bool:
        return self.features is not None and len(self.features.keypoints) >= self.total

    def grow(self, n: int, timings: dict[str, float]) -> Any:
        """The features of the first ``n`` keypoints; only those not described yet go through the networks."""

        done = 0 if self.features is None else len(self.features.keypoints)
        n = min(n, self.total)
        if n <= done:
            return self.features
        cfg = self.engine.config.patch
        with timed(timings, "sampling"):
            keypoints = self.sampler.take(n)
            c = self.cloud
            patches = extract_patches(
                c.points, keypoints[done:n], self.radius, cfg, self.rng, self.gravity_aligned, c.viewpoint, c.index
            )
        with timed(timings, "descriptor"):
            desc, maps = self.engine.describe(patches)
        new = ScaleFeatures(self.scale, self.radius, keypoints, desc, maps, patches.rotations)
        self.features = new if self.features is None else _concatenate(self.features, new)
        return self.features


def _concatenate(a: Any, b: Any) -> Any:
    """``a``'s keypoints followed by ``b``'s; the maps stay channels-last (what :func:`select_maps` reads)."""

    maps = torch.cat((a.maps.permute(0, 2, 3, 1), b.maps.permute(0, 2, 3, 1))).permute(0, 3, 1, 2)
    return ScaleFeatures(
        a.scale,
        a.radius,
        b.keypoints,
        torch.cat((a.descriptors, b.descriptors)),
        maps,
        torch.cat((a.rotations, b.rotations)),
    )


class VoxelizedCloud(NamedTuple):
    """One voxelized, centred cloud of the pair, its radius index (all scales) and the sensor position."""

    points: np.ndarray
    index: RadiusIndex
    viewpoint: np.ndarray


def consensus_margin(search: Any, config: BufferXConfig) -> float:
    """The support margin of an inlier search's consensus, as :mod:`bufferx_o3d.ambiguity` measures the final
    pose's: the consensus inliers over those of the best far hypothesis among the other matches, far from the
    consensus's Kabsch pose (before RANSAC and refinement, which the budget does not wait for). inf when no far
    hypothesis has support."""
    n = search.num_inliers
    if n < 3:
        return 0.0
    T, _ = solve_consensus(*search.inliers, search.distance)
    rival = runner_up_support(
        search.source, search.target, search.rotations, search.translations, search.mask, T, search.distance, config
    )
    k = int(rival.sum())
    return n / k if k else float("inf")


def is_decisive(search: Any, config: BufferXConfig) -> bool:
    """The budget's stop rule: ``decisive_inliers`` consensus inliers and a support margin of ``decisive_margin``."""
    budget = config.keypoint_budget
    if search.num_inliers < budget.decisive_inliers:
        return False
    return budget.decisive_margin == 0 or consensus_margin(search, config) >= budget.decisive_margin


def coarse_to_fine_search(
    engine: Any,
    source: VoxelizedCloud,
    target: VoxelizedCloud,
    boot: Bootstrap,
    rng: np.random.Generator,
    timings: dict[str, float],
) -> Any:
    """:meth:`BufferX.hierarchical_inlier_search` under ``config.keypoint_budget``: the scales in order, each
    growing through :func:`budget_levels` until the consensus over all scales so far is decisive
    (:func:`is_decisive`); the early exit
    after a scale (``early_exit_inliers``) as there. The solver's distance follows the first scale's keypoint
    spacing at its current size (sparser keypoints: true matches lie farther apart)."""
    cfg = engine.config
    levels = budget_levels(cfg.patch.num_keypoints, cfg.keypoint_budget)
    matches, spacing, search, used = [], None, None, {}
    for k, scale in enumerate(cfg.scales):
        radius = boot.radii[scale]
        with timed(timings, "sampling"):
            grow_p, grow_q = (
                GrowingFeatures(engine, c, radius, scale, rng, boot.gravity_aligned) for c in (source, target)
            )
        for n in levels:
            fp, fq = grow_p.grow(n, timings), grow_q.grow(n, timings)
            if k == 0:
                spacing = keypoint_spacing(fp.keypoints)
            scale_matches = engine.match_scale(fp, fq, timings)
            search = engine.cross_scale_consensus(matches + [scale_matches], boot.voxel_size, spacing, timings)
            search.keypoints = {**used, scale: len(fp.keypoints)}
            if (grow_p.complete and grow_q.complete) or is_decisive(search, cfg):
                break
        matches.append(scale_matches)
        used[scale] = len(fp.keypoints)
        if cfg.early_exit_inliers is not None and search.num_inliers >= cfg.early_exit_inliers:
            break
    return search
