"""Pose-graph SLAM: KISS-ICP odometry, BUFFER-X loop closures, incremental GTSAM optimization.

Each scan becomes a node linked to the previous one by a KISS-ICP odometry factor; every
``query_every``-th scan looks for loop closures against earlier scans near its current estimate and
verifies them (:mod:`bufferx_o3d.pipelines.loop_closure`). Of all closures verified so far, the largest
mutually consistent set (or one confident closure alone) is kept in the graph as robust factors
(:mod:`bufferx_o3d.pipelines.closure_consistency`; a closure that a later, larger consistent set contradicts
leaves the graph again), and the graph is re-optimized: by default a batch LM solve (Cauchy kernel on closures) whenever a closure is accepted
(between closures a new node's odometry-chained pose is already optimal), or iSAM2 after every
scan with ``pose_graph.optimizer = "isam2"``.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.io import as_points
from bufferx_o3d.transforms import relative_pose
from bufferx_o3d.validation import MIN_POINTS

from .closure_consistency import ConsistencyMatrix, select_consistent
from .global_registration import GlobalRegistration, default_global_registration
from .loop_closure import (
    LoopClosure,
    LoopClosureConfig,
    median_range,
    odometry_consistency_inputs,
    propose_candidates,
    verify_loop_closure,
)
from .odometry import KissOdometry, OdometryConfig
from .pose_graph import Edge, PoseGraph, PoseGraphConfig
from .run_cache import timing
from .scale import RegistrationScale, compute_registration_scale


class SLAMConfig(BaseModel):
    """Pose graph, loop-closure and scheduling settings."""

    model_config = ConfigDict(extra="forbid")

    odometry: OdometryConfig = Field(
        default_factory=OdometryConfig,
        description="KISS-ICP's settings and the step check that re-registers a failed step by BUFFER-X",
    )
    pose_graph: PoseGraphConfig = Field(default_factory=PoseGraphConfig)
    loop_closure: LoopClosureConfig = Field(default_factory=LoopClosureConfig)
    query_every: int = Field(1, ge=1, description="search for closures at every this-many-th scan")
    query_spacing: Optional[float] = Field(
        None,
        ge=0,
        description="metres travelled (odometry) between two closure searches; default: half the search radius "
        "(the query scan's median range), so a walk and a drive search as often per place, not per scan; 0: at "
        "every query_every-th scan",
    )
    max_query_backoff: int = Field(
        8,
        ge=1,
        description="after a closure search whose candidates all failed verification (no pose, low fitness, few "
        "correspondences) the next one waits twice the spacing, then four times, ... at most this many times "
        "(reset by a verified closure): where registrations keep failing (no overlap with the candidates, an "
        "odometry that is lost) the searches thin out instead of costing a registration at every scan; 1: off",
    )
    keyframe_every: int = Field(
        1,
        ge=1,
        description="keep every this-many-th scan as a keyframe: the loop closures' targets and the map's scans "
        "(memory grows with the keyframes only); every scan gets odometry, a pose and, at query_every, a search",
    )


class LoopClosingSLAM:
    """Feed scans in order with :meth:`add_scan`; read :attr:`poses` (optimized) and :attr:`odometry_poses`.

    :attr:`closures` holds every verified candidate with the current decision (``accepted``: in the graph now).
    ``odometry``: anything with ``register(scan) -> T_world_sensor`` called once per scan in order (default:
    :class:`KissOdometry` with ``config.odometry``, or with ``odometry_config``, an :class:`OdometryConfig` or a
    KISS-ICP ``KISSConfig``), e.g. poses replayed from a cache. :attr:`keyframes` holds every
    ``config.keyframe_every``-th scan (index -> points, float32, 12 bytes a point) as the closures' targets; a query
    scan is registered against them while it is the newest scan, and is kept only if it is a keyframe itself.
    """

    def __init__(
        self,
        global_registration: Optional[GlobalRegistration] = None,
        config: Optional[SLAMConfig] = None,
        odometry_config: Any = None,
        odometry: Any = None,
    ) -> None:
        self.config = config or SLAMConfig()
        self._register = global_registration or default_global_registration()
        if odometry is None:
            odometry = KissOdometry(odometry_config if odometry_config is not None else self.config.odometry)
        self._odometry = odometry
        self.graph = PoseGraph(self.config.pose_graph)
        self.keyframes: dict[int, np.ndarray] = {}
        self.odometry_poses: list[np.ndarray] = []
        self.closures: list[LoopClosure] = []
        self._verified: list[LoopClosure] = []  # passed verification: the candidates of the consistency test
        self._consistency = ConsistencyMatrix(self.config.loop_closure.consistency)  # their pairs, each tested once
        self._path: list[float] = []  # odometry path length up to each pose (_path_lengths)
        self._loop_edges: dict[tuple[int, int], Edge] = {}
        self.scale: Optional[RegistrationScale] = None
        self._last_query: Optional[float] = None  # path length at the last closure search
        self._failed_searches = 0  # closure searches in a row whose candidates all failed verification

    @property
    def poses(self) -> list[np.ndarray]:
        """Current estimate of every scan's ``T_world_sensor``."""
        estimate = self.graph.poses
        return [estimate[k] for k in range(len(self.odometry_poses))]

    def add_scan(
        self, scan: Any, times: Optional[np.ndarray] = None, stamp: Optional[float] = None
    ) -> list[LoopClosure]:
        """Add the next scan (``times``: its points' times, and ``stamp``: its time in seconds, for the odometry's
        deskewing); returns the loop closures verified for it (accepted and rejected)."""
        k = len(self.odometry_poses)
        pts = as_points(scan, name=f"scan {k}", min_points=MIN_POINTS)
        T_odo = self._odometry.register(pts, **timing(times, stamp))
        deskewed = getattr(self._odometry, "deskewed_scan", None) if times is not None else None
        if deskewed is not None:  # the keyframe the closures and the map use: the scan without its sweep's motion
            pts = deskewed
        if k % self.config.keyframe_every == 0:
            self.keyframes[k] = pts.astype(np.float32)
        redeskew = getattr(self._odometry, "redeskew", None) if times is not None else None
        if redeskew is not None:  # the sweep's share just estimated: the keyframes taken before it, deskewed
            self.keyframes.update(redeskew(self.keyframes))
        self.odometry_poses.append(T_odo)
        if k == 0:
            self.graph.add_node(0, T_odo, fixed=True)
        else:
            delta = relative_pose(T_odo, self.odometry_poses[k - 1])
            self.graph.add_node(k, self.graph.poses[k - 1] @ delta)
            trusted = k not in getattr(self._odometry, "unrepaired", ())  # flagged, not repaired: closures may move it
            self.graph.add_edge(k - 1, k, delta, kind="odometry", trusted=trusted)
        if k == 1:
            self.scale = compute_registration_scale(pts, self.keyframes[0])
        changed = False
        found: list[LoopClosure] = []
        if k % self.config.query_every == 0 and self.scale is not None and self._query_due(pts):
            found, changed = self._close_loops(k, self.keyframes[k] if k in self.keyframes else pts.astype(np.float32))
        if self.config.pose_graph.optimizer == "isam2" or changed:
            self.graph.optimize()
        return found

    def _query_due(self, pts: np.ndarray) -> bool:
        """Whether the newest scan (its points ``pts``) searches for closures: ``query_spacing`` metres of path
        since the last search that verified a candidate (a search that finds none costs nothing and does not
        count), times 2 for each search in a row whose candidates all failed verification (at most
        ``max_query_backoff`` times)."""
        spacing = self.config.query_spacing
        if spacing is None:
            radius = self.config.loop_closure.search_radius or median_range(pts)
            spacing = radius / 2
        spacing *= min(2**self._failed_searches, self.config.max_query_backoff)
        return self._last_query is None or self._travelled - self._last_query >= spacing

    def _close_loops(self, j: int, scan: np.ndarray) -> tuple[list[LoopClosure], bool]:
        """Verify the candidates (keyframes) of scan ``j`` (its points: ``scan``), then decide again which of all
        verified closures the graph holds; returns ``j``'s closures (with that decision) and whether the graph's
        closures changed."""
        cfg = self.config.loop_closure
        radius = cfg.search_radius or median_range(scan)
        found = []
        suspects = np.asarray(getattr(self._odometry, "suspects", ()), dtype=np.int64)
        for i in propose_candidates(
            self.poses, j, radius, cfg.min_frame_gap, cfg.max_candidates, cfg.min_travel_factor * radius,
            among=self.keyframes, radius_per_metre=cfg.search_radius_per_metre,
        ):  # fmt: skip
            # odometry across a step its own check flagged is not trusted: no drift bound judges the closure
            trusted = not np.any((suspects > i) & (suspects <= j))
            T_odo, travelled = odometry_consistency_inputs(self.odometry_poses, i, j) if trusted else (None, 0.0)
            found.append(
                verify_loop_closure(i, j, self.keyframes[i], scan, self.scale, self._register, cfg, T_odo, travelled)
            )
        if found:
            self._last_query = self._travelled
            self._failed_searches = 0 if any(c.accepted for c in found) else self._failed_searches + 1
        self.closures.extend(found)
        changed = self._decide([c for c in found if c.accepted])
        now = {(c.i, c.j): c for c in self.closures}
        return [now[(c.i, c.j)] for c in found], changed

    def _path_lengths(self) -> list[float]:
        """:func:`.loop_closure.path_lengths` of :attr:`odometry_poses`, extended by the poses added since the last
        call."""
        poses, path = self.odometry_poses, self._path
        for k in range(len(path), len(poses)):
            path.append(path[-1] + float(np.linalg.norm(poses[k][:3, 3] - poses[k - 1][:3, 3])) if k else 0.0)
        return path

    @property
    def _travelled(self) -> float:
        """Odometry path length up to the newest scan."""
        path = self._path_lengths()
        return path[-1] if path else 0.0

    def _decide(self, verified: list[LoopClosure]) -> bool:
        """Add newly ``verified`` closures to the candidates, decide again which of all candidates the graph
        holds (:func:`.closure_consistency.select_consistent` on the odometry) and update the graph and
        :attr:`closures` (which must hold them) to match; returns whether the graph's closures changed."""
        if not verified:
            return False
        self._verified += verified
        rule = self.config.loop_closure.consistency
        untrusted = getattr(self._odometry, "unrepaired", ())  # flagged by the odometry's check, and kept as it was
        lengths = np.asarray(self._path_lengths())
        self._consistency.add(verified, self.odometry_poses, lengths, untrusted)
        decided = select_consistent(
            self._verified, self.odometry_poses, lengths, rule, untrusted, matrix=self._consistency
        )
        keep = {(c.i, c.j): c for c in decided if c.accepted}
        changed = False
        for key in [key for key in self._loop_edges if key not in keep]:
            self.graph.remove_edge(self._loop_edges.pop(key))
            changed = True
        for key, c in keep.items():
            if key not in self._loop_edges:
                self._loop_edges[key] = self.graph.add_edge(c.i, c.j, c.T_i_j, kind="loop")
                changed = True
        now = {(c.i, c.j): c for c in decided}
        self.closures = [now.get((c.i, c.j), c) for c in self.closures]
        return changed
