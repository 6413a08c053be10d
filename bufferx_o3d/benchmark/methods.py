"""Registration methods behind one interface: BUFFER-X (ours, and two variants) and the classical baselines.

Every method maps ``register(source, target)`` on ``(N, 3)`` arrays to a :class:`MethodResult` with the 4x4
estimate, whether the method itself found a pose, and its time per stage. Baselines need a voxel size: a fixed
default for all datasets, or the per-dataset "oracle" value chosen by :mod:`bufferx_o3d.benchmark.oracle`.

Baseline settings follow Open3D's global registration tutorial: voxel ``v``, normals within ``2v`` (30
neighbours), FPFH within ``5v`` (100 neighbours); RANSAC on feature matches without mutual filter, inlier distance
``1.5v``, edge-length (0.9) and distance checkers, 50k iterations (the paper's cap) at confidence 0.999; FGR with
correspondence distance ``0.5v``. KISS-Matcher (Lim et al., pip ``kiss-matcher``) runs its own FasterPFH
pipeline at resolution ``v``. In a benchmark the baselines keep at most ``baseline_max_points`` points per cloud
after voxelization (a seeded uniform subset), which bounds their time on dense LiDAR scans at small voxels.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Optional

import numpy as np
import open3d as o3d

from bufferx_o3d.fpfh import compute_fpfh, ransac_on_features
from bufferx_o3d.io import as_points, to_open3d
from bufferx_o3d.timing import timed
from bufferx_o3d.validation import MIN_POINTS

BUFFERX_VARIANTS = ("bufferx", "bufferx-raw", "bufferx-rm", "bufferx-km")
BUFFERX_PRESETS = (
    "bufferx-paper",
    "bufferx-balanced",
    "bufferx-fast",
    "bufferx-fp32",
    "bufferx-bf16",
    "bufferx-fast-fp32",
    "bufferx-fast-bf16",
    "bufferx-full",
    "bufferx-fast-full",
)
"""the presets of :meth:`BufferXConfig.preset` ('bufferx' is 'accurate'); a '-fp32' / '-bf16' suffix forces that
precision instead of ``precision='auto'`` (bf16 on a CPU without AVX512-BF16 / AMX is emulated: slow, but
measurable); a '-full' suffix switches the coarse-to-fine keypoint budget off (every N_FPS keypoint at once, the
reference path: the pipeline before the budget)"""
BUFFERX_METHODS = BUFFERX_VARIANTS + BUFFERX_PRESETS
BASELINES = ("fpfh-ransac", "fpfh-fgr", "kiss-matcher")
ORACLE_SUFFIX = "+oracle"
ALL_METHODS = BUFFERX_VARIANTS + BASELINES + tuple(b + ORACLE_SUFFIX for b in BASELINES)
"""what ``--methods all`` runs: the paper's Table 1 methods"""
KNOWN_METHODS = ALL_METHODS + BUFFERX_PRESETS
SPEED_METHODS = ("bufferx", "bufferx-raw") + BUFFERX_PRESETS + ("fpfh-ransac+oracle", "kiss-matcher+oracle")
"""what ``--methods speed`` runs: every BUFFER-X preset next to the tuned baselines"""
LABELS = {
    "bufferx": "BUFFER-X (ours)",
    "bufferx-raw": "BUFFER-X, no refinement",
    "bufferx-paper": "BUFFER-X, paper settings (Table A1)",
    "bufferx-rm": "BUFFER-X, only r_m",
    "bufferx-km": "BUFFER-X + KISS-Matcher solver",
    "bufferx-balanced": "BUFFER-X balanced",
    "bufferx-fast": "BUFFER-X fast",
    "bufferx-fp32": "BUFFER-X fp32",
    "bufferx-bf16": "BUFFER-X bf16",
    "bufferx-fast-fp32": "BUFFER-X fast fp32",
    "bufferx-fast-bf16": "BUFFER-X fast bf16",
    "bufferx-full": "BUFFER-X, all keypoints (reference)",
    "bufferx-fast-full": "BUFFER-X fast, all keypoints (reference)",
    "fpfh-ransac": "FPFH + RANSAC",
    "fpfh-fgr": "FPFH + FGR",
    "kiss-matcher": "KISS-Matcher",
}


class MethodUnavailable(RuntimeError):
    """The method cannot run here (a missing optional package, no trained weights); the message says why."""


@dataclass
class MethodResult:
    """What one registration returned. ``found``: the method reports a pose (right or wrong)."""

    transformation: np.ndarray
    found: bool
    timings: dict[str, float]
    details: dict[str, Any] = field(default_factory=dict)


class Method(ABC):
    """A registration method with fixed settings."""

    name: str

    @abstractmethod
    def register(self, source: np.ndarray, target: np.ndarray) -> MethodResult: ...


def downsample(points: np.ndarray, voxel_size: float, max_points: int = 0, seed: int = 0) -> np.ndarray:
    """Voxel grid filter, then (``max_points > 0``) a seeded uniform subset of at most ``max_points`` points."""
    pts = np.asarray(to_open3d(points).voxel_down_sample(voxel_size).points)
    if 0 < max_points < len(pts):
        keep = np.random.default_rng(seed).choice(len(pts), max_points, replace=False)
        pts = pts[np.sort(keep)]
    return pts


def _check_voxel(voxel_size: float) -> float:
    if not (isinstance(voxel_size, (int, float)) and np.isfinite(voxel_size) and voxel_size > 0):
        raise ValueError(f"voxel_size must be a positive number of metres, got {voxel_size!r}")
    return float(voxel_size)


class _FpfhMethod(Method):
    def __init__(self, voxel_size: float, max_points: int = 0, seed: int = 0):
        self.voxel_size = _check_voxel(voxel_size)
        if max_points < 0:
            raise ValueError(f"max_points must be >= 0 (0: no limit), got {max_points}")
        self.max_points = int(max_points)
        self.seed = int(seed)

    def register(self, source: np.ndarray, target: np.ndarray) -> MethodResult:
        src, tgt = as_points(source, "source"), as_points(target, "target")
        timings: dict[str, float] = {}
        with timed(timings, "downsample"):
            src_d = downsample(src, self.voxel_size, self.max_points, self.seed)
            tgt_d = downsample(tgt, self.voxel_size, self.max_points, self.seed)
        details: dict[str, Any] = {"voxel_size": self.voxel_size, "points": [len(src_d), len(tgt_d)]}
        if min(len(src_d), len(tgt_d)) < MIN_POINTS:
            details["message"] = f"fewer than {MIN_POINTS} points left at voxel {self.voxel_size:g} m"
            return MethodResult(np.eye(4), False, timings, details)
        with timed(timings, "features"):
            ps, fs = compute_fpfh(src_d, self.voxel_size)
            pt, ft = compute_fpfh(tgt_d, self.voxel_size)
        o3d.utility.random.seed(self.seed)
        with timed(timings, "solver"):
            result = self._solve(ps, pt, fs, ft)
        details["num_inliers"] = len(result.correspondence_set)
        return MethodResult(
            np.asarray(result.transformation).copy(), len(result.correspondence_set) >= 3, timings, details
        )

    @abstractmethod
    def _solve(self, ps: Any, pt: Any, fs: Any, ft: Any) -> Any: ...


class FpfhRansac(_FpfhMethod):
    """Open3D FPFH + RANSAC (tutorial settings; ``iterations`` defaults to the paper's 50k)."""

    def __init__(
        self, voxel_size: float, iterations: int = 50_000, confidence: float = 0.999, max_points: int = 0, seed: int = 0
    ):
        super().__init__(voxel_size, max_points, seed)
        if iterations < 1:
            raise ValueError(f"iterations must be positive, got {iterations}")
        self.iterations = int(iterations)
        self.confidence = float(confidence)
        self.name = "fpfh-ransac"

    def _solve(self, ps: Any, pt: Any, fs: Any, ft: Any) -> Any:
        return ransac_on_features(
            ps,
            pt,
            fs,
            ft,
            1.5 * self.voxel_size,
            mutual_filter=False,
            max_iterations=self.iterations,
            confidence=self.confidence,
        )


class FpfhFgr(_FpfhMethod):
    """Open3D FPFH + Fast Global Registration (tutorial settings)."""

    def __init__(self, voxel_size: float, max_points: int = 0, seed: int = 0):
        super().__init__(voxel_size, max_points, seed)
        self.name = "fpfh-fgr"

    def _solve(self, ps: Any, pt: Any, fs: Any, ft: Any) -> Any:
        reg = o3d.pipelines.registration
        option = reg.FastGlobalRegistrationOption(maximum_correspondence_distance=0.5 * self.voxel_size)
        return reg.registration_fgr_based_on_feature_matching(ps, pt, fs, ft, option)


def kiss_matcher_module() -> Any:
    """The ``kiss_matcher`` module, or :class:`MethodUnavailable` saying how to install it."""
    try:
        import kiss_matcher
    except ImportError:
        raise MethodUnavailable("KISS-Matcher is not installed: pip install 'bufferx-o3d[matcher]'") from None
    return kiss_matcher


class KissMatcher(Method):
    """KISS-Matcher end to end (its own voxelization, FasterPFH, graph pruning and GNC solver) at ``voxel_size``.

    With ``max_points`` the clouds are voxelized and thinned here first, as for the FPFH baselines.
    """

    def __init__(self, voxel_size: float, max_points: int = 0, seed: int = 0):
        self.km = kiss_matcher_module()
        self.voxel_size = _check_voxel(voxel_size)
        self.max_points = int(max_points)
        self.seed = int(seed)
        self.name = "kiss-matcher"

    def register(self, source: np.ndarray, target: np.ndarray) -> MethodResult:
        src, tgt = as_points(source, "source"), as_points(target, "target")
        t_start = time.perf_counter()
        if self.max_points > 0:
            src = downsample(src, self.voxel_size, self.max_points, self.seed)
            tgt = downsample(tgt, self.voxel_size, self.max_points, self.seed)
        if min(len(src), len(tgt)) < MIN_POINTS:
            return MethodResult(
                np.eye(4),
                False,
                {"downsample": time.perf_counter() - t_start},
                {
                    "voxel_size": self.voxel_size,
                    "message": f"fewer than {MIN_POINTS} points left at voxel {self.voxel_size:g} m",
                },
            )
        pre = time.perf_counter() - t_start
        matcher = self.km.KISSMatcher(self.km.KISSMatcherConfig(voxel_size=self.voxel_size))
        t0 = time.perf_counter()
        solution = matcher.estimate(src.astype(np.float32), tgt.astype(np.float32))
        wall = time.perf_counter() - t0
        T = np.eye(4)
        T[:3, :3] = np.asarray(solution.rotation, dtype=np.float64)
        T[:3, 3] = np.asarray(solution.translation, dtype=np.float64).ravel()
        timings = {
            "downsample": pre + matcher.get_processing_time(),
            "features": matcher.get_extraction_time(),
            "matching": matcher.get_matching_time(),
            "pruning": matcher.get_rejection_time(),
            "solver": matcher.get_solver_time(),
        }
        timings["other"] = max(wall - sum(timings.values()), 0.0)
        inliers = int(matcher.get_num_final_inliers())
        found = bool(solution.valid) and inliers >= 3
        return MethodResult(
            T if found else np.eye(4),
            found,
            timings,
            {"voxel_size": self.voxel_size, "num_inliers": inliers, "points": [len(src), len(tgt)]},
        )


class BufferXMethod(Method):
    """BUFFER-X through :class:`bufferx_o3d.pipeline.BufferX` (no voxel size or radius asked).

    ``weights``: a checkpoint path, default the bundled weights. Without either, :class:`MethodUnavailable` unless
    ``allow_untrained`` (a randomly initialised network: only for exercising the harness).
    """

    def __init__(
        self,
        config: Any,
        name: str = "bufferx",
        weights: Optional[str] = None,
        allow_untrained: bool = False,
        device: str = "cpu",
    ):
        from bufferx_o3d import weights as bx_weights
        from bufferx_o3d.pipeline import BufferX

        if config.matching.solver == "kiss_matcher":
            kiss_matcher_module()
        network = None
        self.trained = weights is not None or bx_weights.bundled_weights_available()
        if not self.trained:
            if not allow_untrained:
                raise MethodUnavailable("no trained BUFFER-X weights: train them ('bufferx train') or pass weights")
            network = bx_weights.untrained_network(config, device, seed=config.seed)
        self.engine = BufferX(config, device=device, weights=weights, network=network)
        self.name = name

    def register(self, source: np.ndarray, target: np.ndarray) -> MethodResult:
        r = self.engine.register(source, target)
        details = {
            "voxel_size": float(r.voxel_size),
            "radii": {k: float(v) for k, v in r.radii.items()},
            "num_inliers": int(r.num_inliers),
            "num_matches": int(r.num_matches),
            "scales_used": list(r.scales_used),
            "trained_weights": self.trained,
        }
        if r.message:
            details["message"] = r.message
        return MethodResult(
            np.asarray(r.transformation, dtype=np.float64),
            bool(r.success),
            {k: float(v) for k, v in r.timings.items()},
            details,
        )


@dataclass(frozen=True)
class MethodSpec:
    """A method of the benchmark: ``key`` as given on the command line (``'fpfh-ransac+oracle'``)."""

    key: str
    base: str
    oracle: bool
    weights: Optional[str] = None
    """a BUFFER-X variant's own checkpoint (``bufferx@sim3dmatch``), over the run's ``--weights``"""

    @property
    def label(self) -> str:
        return LABELS[self.base] + (" + oracle" if self.oracle else "") + (f" [{self.weights}]" if self.weights else "")


def parse_method(key: str) -> MethodSpec:
    """``'bufferx'``, ``'fpfh-ransac'``, ``'fpfh-ransac+oracle'``, ... (see :data:`KNOWN_METHODS`); a BUFFER-X
    variant may name its checkpoint after an ``@`` (a bundled name or a path: ``bufferx@sim3dmatch``), so that
    one run compares checkpoints."""
    key = key.strip()
    if "@" in key:
        base, _, weights = key.partition("@")
        if base not in BUFFERX_METHODS or not weights:
            raise ValueError(f"{key!r}: only BUFFER-X methods take a checkpoint (bufferx@NAME_OR_PATH)")
        return MethodSpec(key, base, False, weights)
    if key not in KNOWN_METHODS:
        raise ValueError(f"unknown method {key!r}; choose from {', '.join(KNOWN_METHODS)}")
    oracle = key.endswith(ORACLE_SUFFIX)
    return MethodSpec(key, key[: -len(ORACLE_SUFFIX)] if oracle else key, oracle)


def parse_methods(keys: str) -> list[MethodSpec]:
    """A comma-separated list of methods, ``'all'`` (:data:`ALL_METHODS`) or ``'speed'`` (:data:`SPEED_METHODS`);
    repeated names raise."""
    groups = {"all": ALL_METHODS, "speed": SPEED_METHODS}
    names = list(groups[keys.strip()]) if keys.strip() in groups else [k for k in keys.split(",") if k.strip()]
    if not names:
        raise ValueError("no methods given")
    specs = [parse_method(k) for k in names]
    if len({s.key for s in specs}) != len(specs):
        raise ValueError(f"methods repeat: {keys}")
    return specs


@dataclass(frozen=True)
class MethodOptions:
    """Settings shared by every method of a run."""

    default_voxel: float = 0.05
    """fixed baseline voxel [m] for every dataset: the value of Open3D's tutorial"""
    baseline_max_points: int = 20_000
    """baselines keep at most this many points per cloud after voxelization (0: all); bounds their run time on
    dense LiDAR scans at small voxels (FPFH + FGR takes minutes on 90k points)"""
    ransac_iterations: int = 50_000
    seed: int = 0
    weights: Optional[str] = None
    allow_untrained: bool = False
    device: str = "cpu"
    bufferx_overrides: tuple = ()
    """(section, field, value) triples applied to ``BufferXConfig()``, e.g. ``(('patch', 'num_keypoints', 500),)``"""


def bufferx_config(base: str, options: MethodOptions) -> Any:
    """The :class:`~bufferx_o3d.config.BufferXConfig` of a BUFFER-X variant under ``options``."""
    from bufferx_o3d.config import BufferXConfig

    name, _, suffix = base.rpartition("-") if base.endswith(("-fp32", "-bf16", "-full")) else (base, "", "")
    preset = {"bufferx-paper": "paper", "bufferx-balanced": "balanced", "bufferx-fast": "fast"}.get(name, "accurate")
    cfg = BufferXConfig.preset(preset).with_overrides(options.bufferx_overrides).model_dump()
    if suffix == "full":
        cfg["keypoint_budget"]["initial"] = None
    elif suffix:
        cfg["precision"] = suffix
    cfg["matching"]["ransac_iterations"] = options.ransac_iterations
    cfg["seed"] = options.seed
    if base == "bufferx-raw":
        cfg["refinement"]["method"] = "none"
    elif base == "bufferx-rm":
        cfg["scales"] = ("middle",)
    elif base == "bufferx-km":
        cfg["matching"]["solver"] = "kiss_matcher"
    return BufferXConfig.model_validate(cfg)


def resolve_weights(name_or_path: str):
    from bufferx_o3d.weights import resolve_weights as resolve

    return resolve(name_or_path)


def build_method(spec: MethodSpec, options: MethodOptions, voxel_size: Optional[float] = None) -> Method:
    """Instantiate ``spec``; baselines use ``voxel_size`` (required for oracle specs) or the default voxel."""
    if spec.base in BUFFERX_METHODS:
        weights = options.weights if spec.weights is None else str(resolve_weights(spec.weights))
        return BufferXMethod(
            bufferx_config(spec.base, options), spec.key, weights, options.allow_untrained, options.device
        )
    if spec.oracle and voxel_size is None:
        raise ValueError(f"{spec.key}: the oracle voxel size has not been chosen")
    v = options.default_voxel if voxel_size is None else voxel_size
    cap, seed = options.baseline_max_points, options.seed
    if spec.base == "fpfh-ransac":
        return FpfhRansac(v, options.ransac_iterations, max_points=cap, seed=seed)
    if spec.base == "fpfh-fgr":
        return FpfhFgr(v, max_points=cap, seed=seed)
    return KissMatcher(v, max_points=cap, seed=seed)
