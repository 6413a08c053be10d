"""Multi-session mapping: align two sessions of the same place with no initial guess between them.

Each session brings its scans and its own odometry (frame: its first scan). Keyframes of session B
are registered against keyframes of session A by global registration (BUFFER-X: no initial guess,
different sensors allowed) and verified by refinement, fitness and correspondence count. Every
accepted closure implies an alignment ``T_a_b`` (B's odometry frame in A's); the largest group of
closures that agree on it and is backed by the most distinct places is the consensus
(:mod:`.session_consensus`); it seeds the merged pose graph and its closures enter that graph as robust
factors, with both sessions' odometry, and the optimization places B in A's frame. :func:`map_sessions`
merges any number of sessions the same way, with candidates from place recognition.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal, Optional, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from bufferx_o3d.io import as_points
from bufferx_o3d.timing import timed
from bufferx_o3d.transforms import (
    as_transform,
    inverse,
    relative_pose,
)
from bufferx_o3d.validation import MIN_POINTS

from .closure_consistency import ClosureConsistencyConfig, select_consistent
from .global_registration import GlobalRegistration, default_global_registration
from .loop_closure import (
    LoopClosure,
    LoopClosureConfig,
    median_range,
    odometry_inconsistency,
    path_lengths,
    verify_loop_closure,
)
from .place_recognition import describe_scans, make_place_describer, retrieve
from .pose_graph import PoseGraph, PoseGraphConfig
from .scale import RegistrationScale, compute_registration_scale
from .session_consensus import place_consensus, span
from .verification import InProcessEngine, VerificationJob


class SessionAlignmentError(RuntimeError):
    """No consistent set of inter-session closures was found."""


@dataclass
class Session:
    """One recording: scans (sensor frames) and odometry poses ``T_session_sensor``."""

    scans: Sequence[Any]
    poses: Sequence[np.ndarray]

    def __post_init__(self) -> None:
        if len(self.scans) != len(self.poses):
            raise ValueError(f"session: {len(self.scans)} scans but {len(self.poses)} poses")
        if len(self.scans) == 0:
            raise ValueError("session has no scans")
        self.scans = [as_points(s, name=f"scan {k}", min_points=MIN_POINTS) for k, s in enumerate(self.scans)]
        self.poses = [as_transform(T, name=f"pose {k}") for k, T in enumerate(self.poses)]


SESSION_CONSENSUS = {"translation_per_metre": 0.02}
"""where MultiSessionConfig.consensus departs from ClosureConsistencyConfig's defaults (0.1 m per metre within one
trajectory)"""
FLAT_CONSENSUS_KEYS = {
    "consensus_translation": "translation",
    "consensus_rotation_deg": "rotation_deg",
    "consensus_translation_per_metre": "translation_per_metre",
    "consensus_rotation_deg_per_metre": "rotation_deg_per_metre",
}
"""MultiSessionConfig's keys before its tolerances were nested as ``consensus``, and the field each became"""


class MultiSessionConfig(BaseModel):
    """Candidate selection, rejection tests and consensus tolerances."""

    model_config = ConfigDict(extra="forbid")

    candidates: Literal["retrieval", "evenly_spaced"] = Field(
        "retrieval",
        description="map_sessions: place recognition over every keyframe, or evenly spaced keyframes tried pairwise",
    )
    place_descriptor: Literal["bufferx", "scan_context"] = Field("bufferx", description="for 'retrieval'")
    candidates_per_keyframe: int = Field(1, ge=1, description="retrieval: nearest map keyframes kept per query scan")
    max_verifications: int = Field(
        16, ge=1, description="retrieval: registrations per session and map, the most similar candidates first"
    )
    keyframes_per_session: int = Field(5, ge=1, description="evenly spaced scans per session tried pairwise")
    loop_closure: LoopClosureConfig = Field(default_factory=LoopClosureConfig)
    pose_graph: PoseGraphConfig = Field(default_factory=PoseGraphConfig)
    consensus: ClosureConsistencyConfig = Field(
        default_factory=lambda: ClosureConsistencyConfig(**SESSION_CONSENSUS),
        description="when two inter-session closures agree on a session's alignment: the cycle test of "
        "closure_consistency on both sessions' sides, 1 m / 5 deg plus 0.02 m / 0.1 deg per metre of odometry path "
        "between their places (tight, since places must lie consensus_place_separation apart and a look-alike "
        "street agrees over tens of metres); a partial dict keeps these defaults for what it leaves out; its "
        "single_* fields are not read (a session needs min_consensus places)",
    )
    min_consensus: int = Field(
        2, ge=1, description="closures that must agree on the alignment, at as many distinct places"
    )
    consensus_place_separation: float = Field(
        30.0,
        ge=0,
        description="metres two closures' places must lie apart, at the map keyframes (map frame; session A's "
        "scans in align_sessions) and at the session's scans (its odometry frame), to count as two of the "
        "min_consensus places: agreement between closures a few metres apart tests nothing a look-alike street "
        "could not also pass",
    )
    consensus_place_fraction: float = Field(
        0.25,
        ge=0,
        description="at most this share of the session's path length (align_sessions: the shorter session's) is "
        "asked as the place separation (a 12 m session cannot show places 30 m apart; its closures must then lie "
        "3 m apart)",
    )
    consensus_place_range_factor: float = Field(
        1.0,
        ge=0,
        description="at most this many times the session's median scan range is asked as the place separation "
        "(two places one scan radius apart see different geometry: indoors, where scans reach 6 m, two places "
        "6 m apart count as two)",
    )
    anchor_closure: bool = Field(
        True,
        description="retrieval: also verify the map's first scan (its frame is the map frame) against the most "
        "similar scan of each new session, so that the map's attitude does not rest on that scan's odometry alone",
    )
    revisits_per_session: int = Field(
        16,
        ge=0,
        description="retrieval: registrations per session for its own revisits (closures within the session)",
    )
    revisit_min_travel: float = Field(
        50.0, gt=0, description="retrieval: metres of path back to an earlier scan of the session it may revisit"
    )

    @field_validator("consensus", mode="before")
    @classmethod
    def _session_defaults(cls, value: Any) -> Any:
        return {**SESSION_CONSENSUS, **value} if isinstance(value, dict) else value

    @model_validator(mode="before")
    @classmethod
    def _nest_flat_consensus_keys(cls, data: Any) -> Any:
        """Settings written with the flat keys (``consensus_translation`` and the like, :data:`FLAT_CONSENSUS_KEYS`)
        load as ``consensus.translation`` and so on."""
        if not isinstance(data, dict) or not FLAT_CONSENSUS_KEYS.keys() & data.keys():
            return data
        data = dict(data)
        nested = data.get("consensus", {})
        if not isinstance(nested, dict):
            raise ValueError(
                f"give the consensus tolerances either as consensus or as {', '.join(FLAT_CONSENSUS_KEYS)}"
            )
        nested = dict(nested)
        for flat, key in FLAT_CONSENSUS_KEYS.items():
            if flat in data:
                if key in nested:
                    raise ValueError(f"{flat} and consensus.{key} both given; keep consensus.{key}")
                nested[key] = data.pop(flat)
        data["consensus"] = nested
        return data

    def place_separation(self, path_length: float, scene_range: float = float("inf")) -> float:
        """How far apart two closures' places must lie to count as two: ``consensus_place_separation``, or
        ``consensus_place_fraction`` of ``path_length`` (the path of the session being aligned), or
        ``consensus_place_range_factor`` times ``scene_range`` (its scans' median range,
        :func:`scene_range`), whichever is least."""
        return min(
            self.consensus_place_separation,
            self.consensus_place_fraction * path_length,
            self.consensus_place_range_factor * scene_range,
        )


def scene_range(scans: Sequence[np.ndarray], samples: int = 8) -> float:
    """The median over ``samples`` evenly spaced scans of their median range: how far the sensor sees there."""
    return float(np.median([median_range(scans[k]) for k in keyframes_of(len(scans), samples)]))


@dataclass
class MultiSessionResult:
    """``T_a_b`` maps session B's odometry frame into A's; poses of both sessions in A's frame."""

    T_a_b: np.ndarray
    poses_a: list[np.ndarray]
    poses_b: list[np.ndarray]
    closures: list[LoopClosure]
    consensus: list[LoopClosure]
    graph: PoseGraph
    scale: RegistrationScale


def keyframes_of(n: int, k: int) -> list[int]:
    """``k`` evenly spaced indices of ``n`` scans (all of them when ``k >= n``)."""
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(k, n))})


def implied_alignment(a: Session, b: Session, closure: LoopClosure) -> np.ndarray:
    """``T_a_b`` implied by a closure between A's scan ``i`` and B's scan ``j``."""
    return a.poses[closure.i] @ closure.T_i_j @ inverse(b.poses[closure.j])


def align_sessions(
    a: Session,
    b: Session,
    global_registration: Optional[GlobalRegistration] = None,
    config: Optional[MultiSessionConfig] = None,
) -> MultiSessionResult:
    """Find inter-session closures between evenly spaced keyframes, agree on an alignment backed by
    ``min_consensus`` places (the test :func:`map_sessions` makes), and optimize the merged pose graph."""
    cfg = config or MultiSessionConfig()
    register = global_registration or default_global_registration()
    keys_a = keyframes_of(len(a.scans), cfg.keyframes_per_session)
    keys_b = keyframes_of(len(b.scans), cfg.keyframes_per_session)
    scale = compute_registration_scale(b.scans[keys_b[0]], a.scans[keys_a[0]])
    closures = [
        verify_loop_closure(i, j, a.scans[i], b.scans[j], scale, register, cfg.loop_closure)
        for i in keys_a
        for j in keys_b
    ]
    accepted = [c for c in closures if c.accepted]
    lengths_a, lengths_b = path_lengths(a.poses), path_lengths(b.poses)
    implied = [implied_alignment(a, b, c) for c in accepted]
    places = [(0, float(lengths_a[c.i]), float(lengths_b[c.j])) for c in accepted]
    at = [(a.poses[c.i][:3, 3], b.poses[c.j][:3, 3]) for c in accepted]
    # both sides must show the places apart, so the shorter session sets the fraction
    shorter = min(float(lengths_a[-1]), float(lengths_b[-1]))
    sep = cfg.place_separation(shorter, min(scene_range(a.scans), scene_range(b.scans)))
    group, found = place_consensus(accepted, implied, places, at, cfg.consensus, sep)
    if found < cfg.min_consensus:
        reasons = "; ".join(f"A{c.i}-B{c.j}: {c.reason}" for c in closures)
        raise SessionAlignmentError(
            f"{len(group)} agreeing inter-session closures at {found} distinct places (more than {sep:.1f} m "
            f"apart), {cfg.min_consensus} needed ({reasons})"
        )
    consensus = [accepted[k] for k in group]
    best = max(consensus, key=lambda c: c.fitness)
    T_init = implied_alignment(a, b, best)

    offset = len(a.scans)
    graph = PoseGraph.from_odometry(a.poses, config=cfg.pose_graph)
    for k, T in enumerate(b.poses):
        graph.add_node(offset + k, T_init @ T)
        if k:
            graph.add_edge(offset + k - 1, offset + k, relative_pose(T, b.poses[k - 1]))
    for c in consensus:  # as in map_sessions: an accepted closure that disagrees stays out of the graph
        graph.add_edge(c.i, offset + c.j, c.T_i_j, kind="loop")
    est = graph.optimize()
    poses_a = [est[k] for k in range(offset)]
    poses_b = [est[offset + k] for k in range(len(b.scans))]
    return MultiSessionResult(poses_b[0] @ inverse(b.poses[0]), poses_a, poses_b, closures, consensus, graph, scale)


# ------------------------------------------------------------------------------------ many sessions, one map
@dataclass
class SessionMap:
    """Sessions merged into the frame of the first (the map frame).

    ``keyframes[m] = (session, scan)`` names map keyframe ``m``; a closure's ``i`` is such a map keyframe and
    its ``j`` a scan of the session it aligned. ``poses[s]`` and ``T_map_session[s]`` are ``None`` for a session
    left out of the map, with the reason in ``unaligned[s]``. ``revisits[s]``: the verified closures within
    session ``s`` (``i`` and ``j`` both scans of it, ``i`` the earlier).
    """

    poses: list[Optional[list[np.ndarray]]]
    T_map_session: list[Optional[np.ndarray]]
    closures: list[list[LoopClosure]]
    consensus: list[list[LoopClosure]]
    unaligned: dict[int, str]
    keyframes: list[tuple[int, int]]
    graph: PoseGraph
    scales: dict[int, RegistrationScale]
    timings: dict[str, float]
    revisits: list[list[LoopClosure]] = field(default_factory=list)

    @property
    def num_verifications(self) -> int:
        return sum(len(c) for c in self.closures) + sum(len(c) for c in self.revisits)

    def aligned(self) -> list[int]:
        return [s for s, T in enumerate(self.T_map_session) if T is not None]


def retrieval_jobs(
    describer: Any,
    query: np.ndarray,
    database: np.ndarray,
    per_keyframe: int,
    budget: int,
    skip: frozenset = frozenset(),
) -> list[VerificationJob]:
    """Every query keyframe's ``per_keyframe`` nearest map keyframes, the ``budget`` most similar pairs of all
    (pairs in ``skip``, already verified, left out), spread over the session: a pair whose query scan lies
    within ``len(query) / (2 budget)`` scans of one already chosen waits until no other is left, so that the
    closures reach along the whole overlap (where the pose graph needs them against odometry drift) instead
    of piling up at the most distinctive place."""
    idx, dist = retrieve(describer, query, database, per_keyframe)
    pairs = [
        (float(dist[j, r]), j, int(idx[j, r]))
        for j in range(len(query))
        for r in range(idx.shape[1])
        if np.isfinite(dist[j, r]) and (int(idx[j, r]), j) not in skip
    ]
    return _spread(pairs, len(query), budget)


def revisit_jobs(describer: Any, descriptors: np.ndarray, lengths: np.ndarray, min_travel: float, budget: int):
    """Loop closures within one session by place recognition: each scan's nearest earlier scan of the same
    session at least ``min_travel`` metres back along its path (odometry), the ``budget`` most similar pairs
    spread over the session as in :func:`retrieval_jobs`. Job ``i`` is the earlier scan, ``j`` the later one."""
    pairs = []
    for j in range(len(descriptors)):
        earlier = np.flatnonzero(lengths[j] - lengths[:j] >= min_travel)
        if len(earlier) == 0:
            continue
        d = describer.distances(descriptors[j : j + 1], descriptors[earlier])[0]
        k = int(np.argmin(d))
        if np.isfinite(d[k]):
            pairs.append((float(d[k]), j, int(earlier[k])))
    return _spread(pairs, len(descriptors), budget)


def _spread(pairs: list[tuple[float, int, int]], length: int, budget: int) -> list[VerificationJob]:
    """The ``budget`` most similar ``(distance, j, i)`` pairs, one per ``length / (2 budget)`` query scans first."""
    pairs = sorted(pairs)
    gap = length / (2 * budget)
    chosen: list[tuple[float, int, int]] = []
    for pair in pairs:
        if len(chosen) < budget and all(abs(pair[1] - c[1]) >= gap for c in chosen):
            chosen.append(pair)
    for pair in pairs:  # fewer spread pairs than the budget: the nearest of the rest
        if len(chosen) < budget and pair not in chosen:
            chosen.append(pair)
    return [VerificationJob(i, j) for _, j, i in chosen]


def map_sessions(
    sessions: Sequence[Session],
    global_registration: Optional[GlobalRegistration] = None,
    config: Optional[MultiSessionConfig] = None,
    engine: Optional[Any] = None,
    describer: Optional[Any] = None,
    cache: Optional[Any] = None,
) -> SessionMap:
    """Merge any number of sessions into one map, each new session aligned against the merged map of those
    before it.

    Candidates (``config.candidates``): ``'retrieval'`` describes every keyframe of every session (``describer``,
    default from ``config.place_descriptor``, at the scale of the first session's first scan; descriptors
    cached in the folder ``cache``), takes each query
    keyframe's nearest map keyframes and verifies the ``max_verifications`` most similar pairs;
    ``'evenly_spaced'`` tries ``keyframes_per_session`` evenly spaced scans of the session against as many of
    each session in the map. Verification runs on ``engine`` (default: in this process, with
    ``global_registration``; :class:`bufferx_o3d.pipelines.verification.RayEngine` distributes it). A session is
    added when ``min_consensus`` accepted closures agree on its alignment; one that agrees with nothing is left
    out and named in ``unaligned`` (it is tried again whenever the map grows). With ``'retrieval'``, each aligned
    session's keyframes also retrieve their nearest earlier keyframe of the same session at least
    ``revisit_min_travel`` metres back along its path, and the ``revisits_per_session`` most similar pairs are
    verified on ``engine`` and decided as :func:`~.loop_closure.find_loop_closures` decides (the sanity bound
    against the session's odometry, then the largest mutually consistent set, :mod:`.closure_consistency`; loop
    closures within the session: the first session's own drift is otherwise corrected only where other sessions
    overlap it); and the map's first scan, whose frame is the map frame, is verified against its most similar scan of
    each new session (``anchor_closure``). Finally one GTSAM pose graph holds every session's odometry, the
    consensus closures and the accepted revisits (robust factors) and places all aligned sessions in the first
    one's frame.
    """
    cfg = config or MultiSessionConfig()
    if len(sessions) == 0:
        raise ValueError("no sessions given")
    engine = engine or InProcessEngine(global_registration)
    timings = {"descriptors": 0.0, "retrieval": 0.0, "verification": 0.0, "pose_graph": 0.0}
    n = len(sessions)
    descriptors: Optional[list[np.ndarray]] = None
    if cfg.candidates == "retrieval":
        describer = (describer or make_place_describer(cfg.place_descriptor)).for_reference(sessions[0].scans[0])
        with timed(timings, "descriptors"):
            descriptors = [describer.session_normalize(describe_scans(describer, s.scans, cache)) for s in sessions]

    T_map: list[Optional[np.ndarray]] = [np.eye(4)] + [None] * (n - 1)
    keyframes = [(0, k) for k in range(len(sessions[0].scans))]
    map_poses = list(sessions[0].poses)
    lengths = [path_lengths(s.poses) for s in sessions]
    map_lengths = list(lengths[0])
    start = {0: 0}
    closures: list[list[LoopClosure]] = [[] for _ in range(n)]
    consensus: list[list[LoopClosure]] = [[] for _ in range(n)]
    scales: dict[int, RegistrationScale] = {}
    unaligned: dict[int, str] = {}
    pending = list(range(1, n))
    grew = True
    while pending and grew:
        grew = False
        for s in list(pending):
            session = sessions[s]
            tried = frozenset((c.i, c.j) for c in closures[s])
            with timed(timings, "retrieval"):
                if descriptors is not None:
                    database = np.stack([descriptors[m][k] for m, k in keyframes])
                    jobs = retrieval_jobs(
                        describer, descriptors[s], database, cfg.candidates_per_keyframe, cfg.max_verifications, tried
                    )
                    if cfg.anchor_closure:
                        anchor = VerificationJob(0, int(np.argmin(describer.distances(descriptors[s], database[:1]))))
                        if anchor not in jobs and (anchor.i, anchor.j) not in tried:
                            jobs.append(anchor)
                else:
                    queries = keyframes_of(len(session.scans), cfg.keyframes_per_session)
                    jobs = [
                        VerificationJob(start[m] + i, j)
                        for m in start
                        for i in keyframes_of(len(sessions[m].scans), cfg.keyframes_per_session)
                        for j in queries
                        if (start[m] + i, j) not in tried
                    ]
            if jobs:
                targets = {job.i: sessions[keyframes[job.i][0]].scans[keyframes[job.i][1]] for job in jobs}
                if s not in scales:
                    scales[s] = compute_registration_scale(session.scans[jobs[0].j], targets[jobs[0].i])
                with timed(timings, "verification"):
                    closures[s] += engine.verify(jobs, targets, session.scans, scales[s], cfg.loop_closure)
            accepted = [c for c in closures[s] if c.accepted]
            implied = [map_poses[c.i] @ c.T_i_j @ inverse(session.poses[c.j]) for c in accepted]
            places = [(keyframes[c.i][0], map_lengths[c.i], lengths[s][c.j]) for c in accepted]
            at = [(map_poses[c.i][:3, 3], session.poses[c.j][:3, 3]) for c in accepted]
            sep = cfg.place_separation(float(lengths[s][-1]), scene_range(session.scans))
            group, found = place_consensus(accepted, implied, places, at, cfg.consensus, sep)
            if found < cfg.min_consensus:
                unaligned[s] = (
                    f"{len(group)} agreeing closures at {found} distinct places (more than {sep:.1f} m apart; "
                    f"spanning {span(group, at):.1f} m) of {len(accepted)} "
                    f"accepted ({len(closures[s])} verified), {cfg.min_consensus} places needed"
                )
                continue
            best = max(group, key=lambda k: accepted[k].fitness)
            consensus[s] = [accepted[k] for k in group]
            T_map[s] = implied[best]
            start[s] = len(keyframes)
            keyframes += [(s, k) for k in range(len(session.scans))]
            map_poses += [T_map[s] @ T for T in session.poses]
            map_lengths += list(lengths[s])
            unaligned.pop(s, None)
            pending.remove(s)
            grew = True

    revisits: list[list[LoopClosure]] = [[] for _ in range(n)]
    if descriptors is not None and cfg.revisits_per_session:
        for s in start:
            session = sessions[s]
            with timed(timings, "retrieval"):
                jobs = revisit_jobs(
                    describer, descriptors[s], lengths[s], cfg.revisit_min_travel, cfg.revisits_per_session
                )
            if not jobs:
                continue
            targets = {job.i: session.scans[job.i] for job in jobs}
            if s not in scales:
                scales[s] = compute_registration_scale(session.scans[jobs[0].j], targets[jobs[0].i])
            with timed(timings, "verification"):
                found = engine.verify(jobs, targets, session.scans, scales[s], cfg.loop_closure)
            checked = [_odometry_checked(c, session.poses, lengths[s], cfg.loop_closure) for c in found]
            revisits[s] = select_consistent(checked, session.poses, lengths[s], cfg.loop_closure.consistency)

    with timed(timings, "pose_graph"):
        graph = _optimize_map(sessions, start, map_poses, consensus, revisits, cfg)
        est = graph.poses
    out_poses: list[Optional[list[np.ndarray]]] = [None] * n
    for s, first in start.items():
        out_poses[s] = [est[first + k] for k in range(len(sessions[s].poses))]
        T_map[s] = out_poses[s][0] @ inverse(sessions[s].poses[0])
    return SessionMap(out_poses, T_map, closures, consensus, unaligned, keyframes, graph, scales, timings, revisits)


def _odometry_checked(
    closure: LoopClosure, poses: Sequence[np.ndarray], lengths: np.ndarray, config: LoopClosureConfig
) -> LoopClosure:
    """A closure within one session, rejected when it is further from the session's odometry than any drift on
    the path between its scans (the sanity bound :func:`verify_loop_closure` applies within a session)."""
    if not closure.accepted:
        return closure
    problem = odometry_inconsistency(
        closure.T_i_j,
        relative_pose(poses[closure.j], poses[closure.i]),
        abs(lengths[closure.j] - lengths[closure.i]),
        config,
    )
    return replace(closure, accepted=False, reason=problem) if problem else closure


def _optimize_map(
    sessions: Sequence[Session],
    start: dict[int, int],
    initial: Sequence[np.ndarray],
    consensus: Sequence[Sequence[LoopClosure]],
    revisits: Sequence[Sequence[LoopClosure]],
    cfg: MultiSessionConfig,
) -> PoseGraph:
    """One pose graph, optimized: every aligned session's odometry chain, its consensus closures against the
    map and its accepted revisits (closures within the session), the first scan of the first session fixed."""
    graph = PoseGraph(cfg.pose_graph)
    for s, first in start.items():
        poses = sessions[s].poses
        for k in range(len(poses)):
            graph.add_node(first + k, initial[first + k], fixed=first + k == 0)
            if k:
                graph.add_edge(first + k - 1, first + k, relative_pose(poses[k], poses[k - 1]))
    for s, first in start.items():
        for c in consensus[s]:
            graph.add_edge(c.i, first + c.j, c.T_i_j, kind="loop")
        for c in revisits[s]:
            if c.accepted:
                graph.add_edge(first + c.i, first + c.j, c.T_i_j, kind="loop")
    graph.optimize()
    return graph
