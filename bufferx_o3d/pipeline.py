"""The BUFFER-X pipeline on arrays (Algorithm 1): bootstrapping -> patch embedding -> inlier search -> solver.

Only :mod:`bufferx_o3d.api` turns this into Open3D types.
"""

from __future__ import annotations

import os
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any, Optional, Union

import numpy as np
import torch

from .ambiguity import Hypothesis, Rivalry, identity_in_centred_frames, weigh_rivals
from .bootstrapping import Bootstrap, estimate
from .config import BufferXConfig
from .diagnosis import ambiguous, check_cloud, diagnose, no_pose
from .hardware import apply_threads, choose_precision, cpu_capability
from .inlier_search import (
    ScaleMatches,
    consensus_maximization,
    estimate_yaw_offsets,
    mutual_matching,
    pairwise_transforms,
)
from .io import as_points
from .keypoint_budget import VoxelizedCloud, coarse_to_fine_search
from .networks import BufferXNet, fuse_for_inference
from .patch_embedder import Patches, extract_patches
from .refinement import refine_pose
from .sampling import RadiusIndex, farthest_point_sampling, keypoint_spacing, random_subset
from .scale_features import ScaleFeatures
from .solvers import get_solver
from .timing import timed
from .validation import MIN_POINTS, Refusal
from .weights import load_network

STAGES = (
    "bootstrapping",
    "sampling",
    "descriptor",
    "matching",
    "pose",
    "consensus",
    "solver",
    "refinement",
    "ambiguity",
)


@dataclass
class BufferXResult:
    """What :meth:`BufferX.register` found. ``success`` is False when no pose could be trusted (then the
    transformation is the identity with fitness 0 and ``cause`` says why): among them the pose that won but not by
    the margin success needs over its runner-up (``cause`` 'ambiguous', ``runner_up`` and ``rivalry`` still set)."""

    transformation: np.ndarray
    success: bool
    num_inliers: int
    num_matches: int
    source_inliers: np.ndarray  # (I, 3) matched keypoints supporting the pose, source frame
    target_inliers: np.ndarray  # (I, 3) their partners, target frame
    voxel_size: float
    radii: dict[str, float]
    gravity_aligned: bool
    scales_used: tuple[str, ...]
    timings: dict[str, float] = field(default_factory=dict)
    message: str = ""
    cause: str = ""
    """why no pose was found, one of :mod:`bufferx_o3d.diagnosis`'s causes ('too_sparse', 'no_overlap', ...); '' on
    success"""
    unrefined_transformation: Optional[np.ndarray] = None
    """the solver's pose before the local refinement (the paper's output); None when no pose was found"""
    refined: bool = False
    """whether the local refinement's pose was accepted (``message`` says why not otherwise)"""
    fitness: float = 0.0
    """share of the voxelized source points (the refinement's random subset) with a target point within
    ``inlier_distance`` under ``transformation`` (Open3D's meaning); 0 on failure, NaN with refinement 'none'"""
    inlier_rmse: float = 0.0
    """RMSE of those points' distances (NaN with refinement 'none')"""
    inlier_distance: float = 0.0
    """``refinement.fine_factor`` x the bootstrapped voxel: the distance of ``fitness``, ``inlier_rmse`` and of the
    Open3D ``RegistrationResult`` that :mod:`bufferx_o3d.api` returns"""
    inlier_search: Optional["InlierSearch"] = None
    """the hierarchical inlier search: every scale's mutual matches (source keypoints in the source's frame,
    their partners in the target's) and the consensus mask over them; None when it did not run"""
    precision: str = "fp32"
    """the precision the networks ran in: 'bf16' or 'fp32' (``BufferXConfig.precision`` resolved for the device)"""
    hardware: str = ""
    """where it ran: the CPU model and capability (``'AMD EPYC (AVX2)'``) or the CUDA device, and the threads"""
    margin: float = float("nan")
    """how decisively the pose beat its best far rival (:attr:`bufferx_o3d.ambiguity.Rivalry.margin`: its consensus
    inliers over the runner-up's, 1 a tie, inf when nothing far competes); NaN when no pose was found"""
    runner_up: Optional[Hypothesis] = None
    """the best pose far from the winner (pose, consensus inliers, fitness; the caller's frames), None when none"""
    rivalry: Optional[Rivalry] = None
    """the winner (its pose also when refused as ambiguous), the runner-up, the identity's fitness and the margins"""

    @property
    def keypoints_used(self) -> dict[str, int]:
        """Keypoints described per scale and cloud (the source's; the target's are as many unless it has fewer
        points): N_FPS per scale on the reference path, fewer where the keypoint budget stopped early."""
        return dict(self.inlier_search.keypoints) if self.inlier_search is not None else {}


def resolve_device(device: Union[str, torch.device, None]) -> torch.device:
    """'auto' / None: CUDA when available, else CPU."""
    if device is None or str(device) == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device 'cuda' was asked for, but torch sees no CUDA device")
    return dev


def check_geometry(points: np.ndarray, name: str) -> None:
    """Reject clouds that no registration can use: coincident or collinear points (:func:`diagnosis.check_cloud`)."""
    check_cloud(points, name)


class BufferX:
    """Zero-shot registration with one configuration for every sensor and scale.

    >>> reg = BufferX()                       # bundled weights, CPU or CUDA
    >>> result = reg.register(source, target)  # (N, 3) arrays or Open3D clouds
    >>> result.transformation                  # 4x4, maps source into the target frame
    """

    def __init__(
        self,
        config: Optional[BufferXConfig] = None,
        device: Union[str, torch.device, None] = None,
        weights: Union[str, os.PathLike, None] = None,
        network: Optional[BufferXNet] = None,
    ):
        """Load the networks onto ``device`` (``'auto'`` / None: CUDA when available) and resolve the precision.

        A side effect on the whole process: ``config.threads > 0`` sets torch's and Open3D's thread counts
        (:func:`~bufferx_o3d.hardware.apply_threads`) for every computation of the process, not only this object's,
        and they stay set after it is gone; ``threads=0``, the default, leaves them alone.
        """
        self.config = config if config is not None else BufferXConfig()
        self.device = resolve_device(device)
        apply_threads(self.config.threads)
        self.precision = choose_precision(self.config.precision, self.device)
        """'bf16' or 'fp32': ``config.precision`` resolved once for this device (:func:`choose_precision`)"""
        net = network if network is not None else load_network(self.config, weights)
        self.net = fuse_for_inference(net.to(self.device))

    @property
    def hardware(self) -> str:
        """The device the networks run on, as results state it: ``'AMD EPYC (AVX2), 2 threads'``."""
        if self.device.type == "cuda":
            return torch.cuda.get_device_name(self.device)
        return f"{cpu_capability().describe()}, {torch.get_num_threads()} threads"

    # ----------------------------------------------------------------------------------- features
    @property
    def compute_dtype(self) -> torch.dtype:
        """The dtype the networks compute in: bfloat16 autocast where :attr:`precision` is 'bf16' (CPU and CUDA),
        else float32."""
        return torch.bfloat16 if self.precision == "bf16" and self.device.type in ("cpu", "cuda") else torch.float32

    def _autocast(self):
        if self.compute_dtype == torch.bfloat16:
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return nullcontext()

    @torch.no_grad()
    def describe(self, patches: Patches) -> tuple[torch.Tensor, torch.Tensor]:
        """Descriptors (K, D, float32) and cylindrical maps (K, D, H, W, bfloat16 under bf16) of patches, in chunks.

        Patches are taken in order of their distinct point count, and each chunk is cut to the largest count in
        it: a patch's first ``distinct`` slots hold every point of its multiset (see :class:`Patches`), and a
        max-pool over repeats is the same max-pool, so the outputs are unchanged while the per-point layers skip
        the repeats: those that fill sparse patches (LiDAR: about a third of all slots) and the repeated random
        draws of dense ones (a tenth to a quarter of their slots).
        """
        points = patches.points
        K, N = points.shape[:2]
        distinct = np.clip(patches.distinct, 1, N)
        order = np.argsort(distinct, kind="stable")
        D, H, W = self.config.patch.descriptor_dim, self.config.patch.height, self.config.patch.sectors
        # Outputs in the order of the chunks; the maps in the autocast dtype (the 3DCCN's first conv reads them in that
        # dtype anyway) and in the network's channels-last layout: (K, H, W, D) in memory, shown as (K, D, H, W).
        descs = torch.empty(K, D, device=self.device)
        maps = torch.empty(K, H, W, D, device=self.device, dtype=self.compute_dtype)
        with self._autocast():
            for start in range(0, K, self.config.patch.chunk_size):
                idx = order[start : start + self.config.patch.chunk_size]
                d, m = self.net.descriptor(points[torch.from_numpy(idx), : int(distinct[idx].max())].to(self.device))
                descs[start : start + len(idx)] = d
                maps[start : start + len(idx)] = m.permute(0, 2, 3, 1)
        back = torch.from_numpy(np.argsort(order)).to(self.device)  # back to patch order, one gather each
        return descs.index_select(0, back), select_maps(maps.permute(0, 3, 1, 2), back)

    def compute_features(
        self,
        points: np.ndarray,
        radius: float,
        scale: str,
        rng: np.random.Generator,
        gravity_aligned: bool,
        viewpoint: np.ndarray,
        timings: dict[str, float],
        index: Optional[RadiusIndex] = None,
    ) -> ScaleFeatures:
        """FPS keypoints, patches and their network outputs for one (voxelized, centred) cloud.

        ``index``: the cloud's :class:`RadiusIndex` when several scales share it.
        """
        with timed(timings, "sampling"):
            patches = self.sample_patches(points, radius, rng, gravity_aligned, viewpoint, index)
        with timed(timings, "descriptor"):
            desc, cmap = self.describe(patches)
        return ScaleFeatures(scale, radius, patches.keypoints, desc, cmap, patches.rotations)

    def sample_patches(
        self,
        points: np.ndarray,
        radius: float,
        rng: np.random.Generator,
        gravity_aligned: bool,
        viewpoint: Optional[np.ndarray] = None,
        index: Optional[RadiusIndex] = None,
    ) -> Patches:
        """N_FPS keypoints by farthest point sampling and their patches of radius ``radius``, for one voxelized,
        centred cloud (the sampling stage of :meth:`compute_features`)."""
        kp = farthest_point_sampling(points, self.config.patch.num_keypoints, rng, self.config.patch.fps_candidates)
        return extract_patches(points, kp, radius, self.config.patch, rng, gravity_aligned, viewpoint, index)

    def match_scale(self, fp: ScaleFeatures, fq: ScaleFeatures, timings: dict[str, float]) -> ScaleMatches:
        """Mutual matches of one scale and a rigid transform per match from the 3DCCN yaw."""
        with timed(timings, "matching"):
            ip, iq = mutual_matching(fp.descriptors, fq.descriptors)
            sim = (fp.descriptors[ip] * fq.descriptors[iq]).sum(-1).cpu().numpy()
        with timed(timings, "pose"), torch.no_grad(), self._autocast():
            d = estimate_yaw_offsets(self.net, select_maps(fp.maps, ip), select_maps(fq.maps, iq)).float().cpu()
        ip_np, iq_np = ip.cpu().numpy(), iq.cpu().numpy()
        R, t = pairwise_transforms(
            fp.rotations[ip_np],
            fq.rotations[iq_np],
            fp.keypoints[ip_np],
            fq.keypoints[iq_np],
            d,
            self.config.patch.sectors,
        )
        return ScaleMatches(fp.scale, fp.keypoints[ip_np], fq.keypoints[iq_np], R, t, sim)

    # ------------------------------------------------------------------------------- registration
    def register(
        self,
        source: Any,
        target: Any,
        source_viewpoint: Optional[np.ndarray] = None,
        target_viewpoint: Optional[np.ndarray] = None,
    ) -> BufferXResult:
        """Register ``source`` onto ``target``; no voxel size or radius is asked of the caller (Algorithm 1).

        ``*_viewpoint``: where the sensor was, in the cloud's own coordinates. Not needed for scans in their sensor
        frame (the origin); for clouds in map or UTM coordinates it keeps the patch axes facing the sensor, which
        otherwise face the cloud's centre (see :func:`sensor_viewpoint`).
        """
        result = self._register(source, target, source_viewpoint, target_viewpoint)
        result.precision, result.hardware = self.precision, self.hardware
        return result

    def _register(
        self,
        source: Any,
        target: Any,
        source_viewpoint: Optional[np.ndarray],
        target_viewpoint: Optional[np.ndarray],
    ) -> BufferXResult:
        cfg = self.config
        timings = {k: 0.0 for k in STAGES}
        rng = np.random.default_rng(cfg.seed)
        src = prepare_cloud(source, "source", cfg.max_points, rng, source_viewpoint)
        tgt = prepare_cloud(target, "target", cfg.max_points, rng, target_viewpoint)
        with timed(timings, "bootstrapping"):
            boot = estimate(src.points, tgt.points, cfg.bootstrapping, rng)
            src_v, tgt_v = boot.voxelized(src.points, tgt.points)
        problem = unusable_bootstrap(boot, src_v, tgt_v, src.points, tgt.points, cfg)
        if problem is not None:
            return self._failure(boot, timings, problem)
        search = self.hierarchical_inlier_search(src_v, tgt_v, src.viewpoint, tgt.viewpoint, boot, rng, timings)
        found = search.moved(src.mean, tgt.mean)
        clouds = [(src.points, "source")] + ([] if target is source else [(tgt.points, "target")])
        smallest = min(boot.radii[s] for s in cfg.scales)  # the smallest patches, for naming a noisy plane
        if search.num_inliers < cfg.matching.min_inliers:
            failed = self._failure(
                boot,
                timings,
                no_pose(cfg, "consensus", search.num_inliers, search.num_matches, clouds, smallest),
                search.num_matches,
                search.scales_used,
            )
            failed.inlier_search = found
            return failed
        s_in, t_in = search.inliers
        with timed(timings, "solver"):
            T_c, inl = get_solver(cfg.matching, cfg.seed)(s_in, t_in, search.distance)
        if len(inl) < cfg.matching.min_inliers:
            failed = self._failure(
                boot,
                timings,
                no_pose(cfg, "solver", len(inl), search.num_matches, clouds, smallest),
                search.num_matches,
                search.scales_used,
            )
            failed.num_inliers = int(len(inl))
            failed.source_inliers, failed.target_inliers = s_in[inl] + src.mean, t_in[inl] + tgt.mean
            failed.inlier_search = found
            return failed
        with timed(timings, "refinement"):
            refined = refine_pose(src_v, tgt_v, T_c, boot.voxel_size, search.distance, s_in[inl], cfg.refinement, rng)
        with timed(timings, "ambiguity"):
            rivalry = self.rivalry(src_v, tgt_v, search, refined.transformation, boot, src.mean, tgt.mean, rng)
        if not rivalry.decisive:
            failed = self._failure(boot, timings, ambiguous(rivalry.describe()), search.num_matches, search.scales_used)
            failed.inlier_search = found
            failed.rivalry, failed.runner_up, failed.margin = rivalry, rivalry.runner_up, rivalry.margin
            return failed
        return BufferXResult(
            transformation=_uncentre(refined.transformation, src.mean, tgt.mean),
            success=True,
            num_inliers=int(len(inl)),
            num_matches=search.num_matches,
            source_inliers=s_in[inl] + src.mean,
            target_inliers=t_in[inl] + tgt.mean,
            voxel_size=boot.voxel_size,
            radii=dict(boot.radii),
            gravity_aligned=boot.gravity_aligned,
            scales_used=search.scales_used,
            timings=timings,
            message="" if refined.accepted or cfg.refinement.method == "none" else refined.message,
            unrefined_transformation=_uncentre(T_c, src.mean, tgt.mean),
            refined=refined.accepted,
            fitness=refined.fitness,
            inlier_rmse=refined.inlier_rmse,
            inlier_distance=refined.fine_distance,
            inlier_search=found,
            margin=rivalry.margin,
            runner_up=rivalry.runner_up,
            rivalry=rivalry,
        )

    def rivalry(
        self,
        src_v: np.ndarray,
        tgt_v: np.ndarray,
        search: "InlierSearch",
        T_c: np.ndarray,
        boot: Bootstrap,
        mu_s: np.ndarray,
        mu_t: np.ndarray,
        rng: np.random.Generator,
    ) -> Rivalry:
        """The final pose ``T_c`` (centred frames) against its runner-up and the identity
        (:func:`bufferx_o3d.ambiguity.weigh_rivals`), with the poses in the caller's frames."""
        rivalry, _ = weigh_rivals(
            src_v,
            tgt_v,
            search.source,
            search.target,
            search.rotations,
            search.translations,
            search.mask,
            T_c,
            search.distance,
            boot.voxel_size,
            identity_in_centred_frames(mu_s, mu_t),
            self.config,
            rng,
            min(boot.radii.values()),
        )
        for h in (rivalry.winner, rivalry.runner_up):
            if h is not None:
                h.transformation = _uncentre(h.transformation, mu_s, mu_t)
        return rivalry

    def hierarchical_inlier_search(
        self,
        src_v: np.ndarray,
        tgt_v: np.ndarray,
        vp_s: np.ndarray,
        vp_t: np.ndarray,
        boot: Bootstrap,
        rng: np.random.Generator,
        timings: dict[str, float],
    ) -> InlierSearch:
        """Sec. 4.2-4.3 over the scales: features, mutual matches and pairwise poses per scale, then the
        cross-scale consensus; stops after a scale once ``early_exit_inliers`` consensus inliers are found."""
        cfg = self.config
        matches: list[ScaleMatches] = []
        spacing = None
        search = None
        used: dict[str, int] = {}
        with timed(timings, "sampling"):
            largest = max(boot.radii[s] for s in cfg.scales)
            src_index, tgt_index = RadiusIndex(src_v, largest), RadiusIndex(tgt_v, largest)
        if cfg.keypoint_budget.initial is not None:
            source, target = VoxelizedCloud(src_v, src_index, vp_s), VoxelizedCloud(tgt_v, tgt_index, vp_t)
            return coarse_to_fine_search(self, source, target, boot, rng, timings)
        for scale in cfg.scales:
            radius = boot.radii[scale]
            fp = self.compute_features(src_v, radius, scale, rng, boot.gravity_aligned, vp_s, timings, src_index)
            fq = self.compute_features(tgt_v, radius, scale, rng, boot.gravity_aligned, vp_t, timings, tgt_index)
            if spacing is None:
                spacing = keypoint_spacing(fp.keypoints)
            matches.append(self.match_scale(fp, fq, timings))
            search = self.cross_scale_consensus(matches, boot.voxel_size, spacing, timings)
            used[scale] = len(fp.keypoints)
            search.keypoints = dict(used)
            if cfg.early_exit_inliers is not None and search.num_inliers >= cfg.early_exit_inliers:
                break
        return search

    def cross_scale_consensus(
        self, matches: list[ScaleMatches], voxel_size: float, spacing: float, timings: dict[str, float]
    ) -> InlierSearch:
        """Eq. 10 over the matches of the scales so far, at the solver's distance for this voxel and spacing."""
        cfg = self.config
        distance = self.solver_distance(voxel_size, spacing)
        with timed(timings, "consensus"):
            src_all, tgt_all, mask = consensus_maximization(
                matches,
                cfg.matching.inlier_factor * distance,
                cfg.matching.range_factor * np.pi / cfg.patch.sectors,
            )
        return InlierSearch(src_all, tgt_all, mask, distance, tuple(m.scale for m in matches), *hypotheses(matches))

    def solver_distance(self, voxel_size: float, spacing: float) -> float:
        """RANSAC / consensus inlier distance from the voxel size and the keypoint spacing."""
        m = self.config.matching
        return max(m.ransac_distance_factor * voxel_size, m.spacing_factor * spacing)

    def _failure(
        self,
        boot: Bootstrap,
        timings: dict[str, float],
        refusal: Refusal,
        num_matches: int = 0,
        used: tuple[str, ...] = (),
    ) -> BufferXResult:
        return BufferXResult(
            transformation=np.eye(4),
            success=False,
            num_inliers=0,
            num_matches=num_matches,
            source_inliers=np.zeros((0, 3)),
            target_inliers=np.zeros((0, 3)),
            voxel_size=boot.voxel_size,
            radii=dict(boot.radii),
            gravity_aligned=boot.gravity_aligned,
            scales_used=tuple(used),
            timings=timings,
            message=refusal.message,
            cause=refusal.cause,
            inlier_distance=self.config.refinement.fine_factor * boot.voxel_size,
        )


@dataclass
class InlierSearch:
    """The hierarchical inlier search's output: every scale's matches (keypoints, centred frames), the consensus
    mask over them and the solver's inlier distance."""

    source: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    distance: float
    scales_used: tuple[str, ...]
    rotations: Optional[np.ndarray] = None
    """(N, 3, 3): the pose hypothesis of each match (Eq. 9), mapping the source frame into the target's"""
    translations: Optional[np.ndarray] = None
    """(N, 3)"""
    keypoints: dict[str, int] = field(default_factory=dict)
    """source keypoints described per scale (:attr:`BufferXResult.keypoints_used`)"""

    @property
    def num_matches(self) -> int:
        return len(self.source)

    @property
    def num_inliers(self) -> int:
        return int(self.mask.sum())

    @property
    def inliers(self) -> tuple[np.ndarray, np.ndarray]:
        return self.source[self.mask], self.target[self.mask]

    def moved(self, source_offset: np.ndarray, target_offset: np.ndarray) -> "InlierSearch":
        """The same search with the source keypoints shifted by ``source_offset`` and the target ones by
        ``target_offset`` (from the centred frames back to the caller's)."""
        t = None
        if self.translations is not None:
            t = self.translations + target_offset - self.rotations @ np.asarray(source_offset, dtype=np.float64)
        return InlierSearch(
            self.source + source_offset,
            self.target + target_offset,
            self.mask,
            self.distance,
            self.scales_used,
            self.rotations,
            t,
            dict(self.keypoints),
        )


def hypotheses(matches: list[ScaleMatches]) -> tuple[np.ndarray, np.ndarray]:
    """Every scale's per-match rotations (M, 3, 3) and translations (M, 3), in the order of the search's rows."""
    if not matches:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    return np.concatenate([m.rotations for m in matches]), np.concatenate([m.translations for m in matches])


@dataclass
class PreparedCloud:
    """A cloud ready for bootstrapping: checked, subsampled to ``max_points``, centred in float64 (before anything
    turns float32, for UTM-sized coordinates), with the sensor position in the centred frame."""

    points: np.ndarray
    mean: np.ndarray
    viewpoint: np.ndarray


def prepare_cloud(
    cloud: Any, name: str, max_points: int, rng: np.random.Generator, viewpoint: Optional[Any] = None
) -> PreparedCloud:
    """The preparation shared by :meth:`BufferX.register` and :func:`bufferx_o3d.api.compute_bufferx_feature`."""
    pts = as_points(cloud, name, MIN_POINTS)
    check_geometry(pts, name)
    pts = random_subset(pts, max_points, rng)
    mean = pts.mean(axis=0)
    centred = pts - mean
    vp = sensor_viewpoint(centred, mean) if viewpoint is None else _viewpoint(viewpoint, mean, name)
    return PreparedCloud(centred, mean, vp)


def unusable_bootstrap(
    boot: Bootstrap,
    src_v: np.ndarray,
    tgt_v: np.ndarray,
    src_c: np.ndarray,
    tgt_c: np.ndarray,
    config: BufferXConfig,
) -> Optional[Refusal]:
    """Why the bootstrapped pair cannot be registered (None when it can): :func:`bufferx_o3d.diagnosis.diagnose` on
    the centred clouds and their voxel grids."""
    return diagnose(src_c, tgt_c, config, boot.voxel_size, boot.radii, (src_v, tgt_v))


def select_maps(maps: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``maps[index]`` for channels-last (K, D, H, W) maps, as :meth:`BufferX.describe` returns them: one row gather
    of the (K, H*W*D) memory, several times faster than indexing the 4-D tensor, which copies element by element."""
    K, D, H, W = maps.shape
    rows = maps.permute(0, 2, 3, 1).reshape(K, H * W * D)  # a view when the maps are channels-last
    return rows.index_select(0, index).view(-1, H, W, D).permute(0, 3, 1, 2)


def sensor_viewpoint(centred: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Where the sensor probably was, in the centred frame: the original origin (scans are in the
    sensor frame, as real scans are), unless the origin lies far outside the cloud (map or UTM
    coordinates), in which case the cloud's centre is the better guess.
    """
    extent = float(np.percentile(np.linalg.norm(centred[:: max(1, len(centred) // 5000)], axis=1), 99))
    return -mean if float(np.linalg.norm(mean)) <= 2.0 * max(extent, 1e-9) else np.zeros(3)


def _viewpoint(value: Any, mean: np.ndarray, name: str) -> np.ndarray:
    vp = np.asarray(value, dtype=np.float64)
    if vp.shape != (3,) or not np.all(np.isfinite(vp)):
        raise ValueError(f"{name}_viewpoint must be 3 finite coordinates, got {value!r}")
    return vp - mean


def _uncentre(T_c: np.ndarray, mu_s: np.ndarray, mu_t: np.ndarray) -> np.ndarray:
    """T for the original frames from T_c between the centred ones: x_t = R (x_s - mu_s) + t + mu_t."""
    T = T_c.copy()
    T[:3, 3] = T_c[:3, 3] + mu_t - T_c[:3, :3] @ mu_s
    return T
