"""Loop closures: propose candidate pairs, verify them by global registration + refinement, keep the consistent ones.

A candidate is an earlier scan whose estimated position is near the query's. Verification registers
the two scans with the injected global registration (BUFFER-X by default: no initial guess needed, so
drifted odometry does not matter), refines the pose, and rejects the closure when

* the global registration found no pose (identity with fitness 0, BUFFER-X's failure signal),
* the refinement's fitness (share of source points with a target point within 1.5 voxels) is low,
* too few points correspond,
* the pose puts more than ``max_free_space_violation`` of one scan in space the other scan's sensor saw through
  (:mod:`bufferx_o3d.pipelines.free_space`: a half turn, a wall laid onto another wall, a look-alike one block
  along; the check registration cannot fake), or
* the pose is further from odometry than any odometry drifts (``drift_bound_*``: a
  loose sanity bound of 5 m plus 30 % of the path between the two scans; skipped between sessions).

Which of the verified closures to believe is then decided by their mutual consistency through odometry, not by
how far odometry drifted (:mod:`bufferx_o3d.pipelines.closure_consistency`, pairwise consistency maximization):
the largest set of closures that agree with each other, or one confident closure alone. The kept closures go
into the pose graph as robust factors (:mod:`bufferx_o3d.pipelines.pose_graph`), the second line of defence.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Optional, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from bufferx_o3d.transforms import as_transform, relative_pose, rotation_error, translation_error

from .closure_consistency import ClosureConsistencyConfig, select_consistent
from .free_space import MAX_VIOLATION, free_space_violation
from .global_registration import GlobalRegistration, default_global_registration
from .refine import PipelineRefinementConfig, refine_registration
from .scale import RegistrationScale


class LoopClosureConfig(BaseModel):
    """Candidate search and rejection thresholds."""

    model_config = ConfigDict(extra="forbid")

    search_radius: Optional[float] = Field(
        None, gt=0, description="metres between estimated positions; default: the query scan's median range"
    )
    search_radius_per_metre: float = Field(
        0.02,
        ge=0,
        description="the search radius grows by this share of the odometry path between a candidate and the query "
        "scan: the further apart along the path, the further the revisit may lie from where odometry puts it "
        "(odometry drifts by about 1-2 % of the path; the consistency tolerance allows 2 %). 0: a fixed radius",
    )
    min_frame_gap: int = Field(10, ge=1, description="never pair a scan with its last this-many predecessors")
    max_candidates: int = Field(1, ge=1, description="candidates verified per query scan, nearest first")
    min_travel_factor: float = Field(
        3.0, ge=0, description="candidates must lie at least this many search radii back along the path"
    )
    min_fitness: float = Field(0.3, ge=0, le=1)
    min_correspondences: int = Field(100, ge=3)
    max_free_space_violation: Optional[float] = Field(
        MAX_VIOLATION,
        ge=0,
        le=1,
        description="reject a closure whose pose puts more than this share of either scan in space the other scan's "
        "sensor saw through (free_space.free_space_violation; scans in their sensor's frame, as LiDAR drivers and "
        "depth cameras give them). Chosen on the handheld walks and lap of tuning seeds 0 and 1 and the real "
        "KITTI scans: right poses at most 0.6 %, wrong ones at least 3.9 % (docs/slam-cli.md); None: off, for "
        "clouds with no single viewpoint (fused fragments)",
    )
    drift_bound_translation: float = Field(
        5.0,
        ge=0,
        description="sanity bound: metres a closure may disagree with odometry on top of the drift share (a closure "
        "further off than any odometry drifts is wrong; which closures to believe is decided by 'consistency')",
    )
    drift_bound_rotation_deg: float = Field(30.0, ge=0, description="sanity bound: degrees on top of the drift share")
    drift_bound_per_metre: float = Field(
        0.3, ge=0, description="sanity bound: translation drift (m) allowed per metre travelled between the two scans"
    )
    drift_bound_deg_per_metre: float = Field(
        0.5, ge=0, description="sanity bound: rotation drift (deg) allowed per metre travelled"
    )
    consistency: ClosureConsistencyConfig = Field(
        default_factory=ClosureConsistencyConfig,
        description="which verified closures to accept: the largest mutually consistent set (PCM)",
    )
    refinement: PipelineRefinementConfig = Field(default_factory=PipelineRefinementConfig)

    @model_validator(mode="before")
    @classmethod
    def _old_names(cls, data: Any) -> Any:
        """Settings files written before the sanity bound's fields were named ``drift_bound_*`` still load (its
        old ``consistency_*`` names looked like the PCM rule's, ``consistency``)."""
        if isinstance(data, dict):
            data = dict(data)
            for old, new in RENAMED.items():
                if old in data and new not in data:
                    data[new] = data.pop(old)
        return data


RENAMED = {
    "consistency_translation": "drift_bound_translation",
    "consistency_rotation_deg": "drift_bound_rotation_deg",
    "drift_per_metre": "drift_bound_per_metre",
    "drift_deg_per_metre": "drift_bound_deg_per_metre",
}
"""old LoopClosureConfig field names -> new"""


@dataclass(frozen=True)
class LoopClosure:
    """A verified (or rejected) closure between scan ``i`` (target) and scan ``j`` (source)."""

    i: int
    j: int
    T_i_j: np.ndarray
    fitness: float
    inlier_rmse: float
    num_correspondences: int
    accepted: bool
    reason: str


def median_range(scan: np.ndarray) -> float:
    """Median distance of a scan's points from its sensor (the scan's own origin)."""
    return float(np.median(np.linalg.norm(scan, axis=1)))


def path_lengths(poses: Sequence[np.ndarray]) -> np.ndarray:
    """Cumulative distance travelled up to each pose."""
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(poses[:-1], poses[1:])]
    return np.concatenate([[0.0], np.cumsum(steps)])


def propose_candidates(
    poses: Sequence[np.ndarray],
    query: int,
    radius: float,
    min_frame_gap: int,
    max_candidates: int,
    min_travel: float = 0.0,
    among: Optional[Iterable[int]] = None,
    radius_per_metre: float = 0.0,
) -> list[int]:
    """Earlier scans within ``radius`` of scan ``query``'s position, nearest first.

    Scans closer than ``min_frame_gap`` frames, or than ``min_travel`` metres of path, to the query
    are left out: they are already linked by odometry, and a loop closure is a return to a place.
    ``among``: only these scan indices may be candidates (the keyframes kept in memory); default: every scan.
    ``radius_per_metre``: each candidate's radius grows by this share of the path between it and the query (the
    position uncertainty odometry's drift adds; :attr:`LoopClosureConfig.search_radius_per_metre`).
    """
    if not 0 <= query < len(poses):
        raise ValueError(f"query {query} is not a pose index (0..{len(poses) - 1})")
    if radius <= 0:
        raise ValueError(f"radius must be positive, got {radius}")
    earlier = np.arange(0, query - min_frame_gap + 1)
    if among is not None:
        earlier = np.intersect1d(earlier, np.fromiter(among, dtype=np.int64))
    if radius_per_metre < 0:
        raise ValueError(f"radius_per_metre must be >= 0, got {radius_per_metre}")
    apart = np.zeros(len(earlier))  # path between each candidate and the query
    if (min_travel > 0 or radius_per_metre > 0) and len(earlier):
        lengths = path_lengths(poses[: query + 1])
        apart = lengths[query] - lengths[earlier]
        keep = apart >= min_travel
        earlier, apart = earlier[keep], apart[keep]
    if len(earlier) == 0:
        return []
    here = poses[query][:3, 3]
    dist = np.array([np.linalg.norm(poses[k][:3, 3] - here) for k in earlier])
    within = dist < radius + radius_per_metre * apart  # nearest first: those within the plain radius come first
    return [int(k) for k in earlier[within][np.argsort(dist[within], kind="stable")][:max_candidates]]


def verify_loop_closure(
    i: int,
    j: int,
    target: np.ndarray,
    source: np.ndarray,
    scale: RegistrationScale,
    global_registration: GlobalRegistration,
    config: Optional[LoopClosureConfig] = None,
    odometry_T_i_j: Optional[np.ndarray] = None,
    distance_travelled: float = 0.0,
) -> LoopClosure:
    """Register scan ``j`` (``source``) onto scan ``i`` (``target``) and decide whether to keep it.

    ``odometry_T_i_j`` is what odometry says the relative pose is, and ``distance_travelled`` the
    path length between the two scans; without it (between sessions) the consistency test is skipped.
    """
    cfg = config or LoopClosureConfig()
    coarse = global_registration(source, target)
    if coarse.fitness == 0 and len(coarse.correspondence_set) == 0:
        # BUFFER-X's way of saying it found no pose it trusts (identity, fitness 0): nothing to refine.
        return LoopClosure(
            i, j, np.asarray(coarse.transformation), 0.0, 0.0, 0, False, "global registration found no pose"
        )
    refined = refine_registration(
        source, target, as_transform(coarse.transformation, "global registration"), cfg.refinement, scale=scale
    )
    res = refined.result
    n = len(res.correspondence_set)

    def closure(accepted: bool, reason: str) -> LoopClosure:
        return LoopClosure(
            i, j, refined.transformation, float(res.fitness), float(res.inlier_rmse), n, accepted, reason
        )

    if res.fitness < cfg.min_fitness:
        return closure(False, f"fitness {res.fitness:.2f} < {cfg.min_fitness}")
    if n < cfg.min_correspondences:
        return closure(False, f"{n} correspondences < {cfg.min_correspondences}")
    if cfg.max_free_space_violation is not None:
        space = free_space_violation(target, source, refined.transformation)
        if space.violation > cfg.max_free_space_violation:
            return closure(
                False,
                f"free space violated: the pose puts {100 * space.violation:.1f} % of a scan where the other scan's "
                f"sensor saw through (at most {100 * cfg.max_free_space_violation:.1f} %)",
            )
    if odometry_T_i_j is not None:
        problem = odometry_inconsistency(refined.transformation, odometry_T_i_j, distance_travelled, cfg)
        if problem:
            return closure(False, problem)
    return closure(True, "accepted")


def odometry_inconsistency(
    T_i_j: np.ndarray, odometry_T_i_j: np.ndarray, distance_travelled: float, config: LoopClosureConfig
) -> str:
    """Why a closure's pose disagrees with odometry by more than any drift over ``distance_travelled`` metres
    (the sanity bound ``drift_bound_*``); an empty string when it is within it."""
    dt = translation_error(T_i_j, odometry_T_i_j)
    dr = rotation_error(T_i_j, odometry_T_i_j)
    t_tol = config.drift_bound_translation + config.drift_bound_per_metre * distance_travelled
    r_tol = config.drift_bound_rotation_deg + config.drift_bound_deg_per_metre * distance_travelled
    if dt > t_tol or dr > r_tol:
        return (
            f"further from odometry than any drift: {dt:.2f} m / {dr:.1f} deg off "
            f"(sanity bound {t_tol:.2f} m / {r_tol:.1f} deg)"
        )
    return ""


def odometry_consistency_inputs(poses: Sequence[np.ndarray], i: int, j: int) -> tuple[np.ndarray, float]:
    """``(T_i_j, distance travelled)`` from odometry poses, for :func:`verify_loop_closure`."""
    lengths = path_lengths(poses)
    return relative_pose(poses[j], poses[i]), float(abs(lengths[j] - lengths[i]))


def find_loop_closures(
    scans: Sequence[Any],
    poses: Sequence[np.ndarray],
    scale: RegistrationScale,
    global_registration: Optional[GlobalRegistration] = None,
    config: Optional[LoopClosureConfig] = None,
    queries: Optional[Sequence[int]] = None,
) -> list[LoopClosure]:
    """Propose and verify closures for each query scan (default: all) against earlier scans, and accept the
    largest mutually consistent set of the verified ones (:func:`.closure_consistency.select_consistent`).

    Every proposed closure is returned, the rejected ones with their reason; none is proposed when no scan
    comes back near an earlier one (a sequence without a revisit, or a single scan)."""
    cfg = config or LoopClosureConfig()
    register = global_registration or default_global_registration()
    if len(scans) != len(poses):
        raise ValueError(f"{len(scans)} scans but {len(poses)} poses")
    out = []
    for j in range(len(scans)) if queries is None else queries:
        radius = cfg.search_radius or median_range(scans[j])
        for i in propose_candidates(
            poses, j, radius, cfg.min_frame_gap, cfg.max_candidates, cfg.min_travel_factor * radius,
            radius_per_metre=cfg.search_radius_per_metre,
        ):  # fmt: skip
            T_odo, travelled = odometry_consistency_inputs(poses, i, j)
            out.append(verify_loop_closure(i, j, scans[i], scans[j], scale, register, cfg, T_odo, travelled))
    return select_consistent(out, poses, path_lengths(poses), cfg.consistency)


def closure_summary(closures: Sequence[LoopClosure], num_scans: int) -> str:
    """One line on what loop closing found: how many closures were accepted of those verified, or why there
    were none (a single scan; no scan came back near an earlier one; none verified or consistent)."""
    if num_scans < 2:
        return f"{num_scans} scan: no loop closure (a closure needs a scan that returns to a place seen before)"
    if not closures:
        return (
            f"{num_scans} scans, no loop closure: no scan came back near an earlier scan far enough back along the "
            "path (the sequence has no revisit)"
        )
    accepted = sum(c.accepted for c in closures)
    line = f"{num_scans} scans, {accepted} of {len(closures)} closures accepted"
    if accepted:
        return line
    reasons = sorted({c.reason for c in closures})
    return f"{line}, no loop closed ({'; '.join(reasons[:3])})"
