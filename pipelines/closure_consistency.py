"""Which verified loop closures to believe: pairwise consistency maximization (PCM) through odometry.

Mangelson et al., "Pairwise Consistent Measurement Set Maximization for Robust Multi-robot Map Merging"
(ICRA 2018), as Kimera-Multi and LAMP use it. Two closures ``a = (i, j)`` and ``b = (k, l)`` (``T_i_j`` and
``T_k_l``, each registering scan ``j`` onto scan ``i``) are consistent when the cycle

    T_i_k (odometry)  T_k_l (closure b)  T_l_j (odometry)  T_i_j (closure a)^-1

is near the identity. The odometry in the cycle covers only the path between the two closures' scans (``i`` to
``k`` and ``l`` to ``j``), not the path of the loop, so the test does not depend on how far odometry drifted
around the loop: two closures of one revisit a few metres apart are checked over a few metres of odometry
whatever the drift over the lap. The tolerance grows with that path, as odometry covariance does
(:class:`ClosureConsistencyConfig`). The accepted closures are the largest set in which every two are
consistent (a maximum clique; ties: the higher total fitness). A closure that agrees with no other (a loop
closed by one revisit) is accepted alone only when its registration is confident (fitness and correspondence
count, ``single_*``) and it is the most confident of the closures left; the robust pose graph
(:mod:`bufferx_o3d.pipelines.pose_graph`) stays the second line of defence. Through an odometry step known to be
wrong no two closures vouch for or contradict each other, so the closures beyond it form a set of their own
(:func:`choose`).

The same test serves :func:`~bufferx_o3d.pipelines.loop_closure.find_loop_closures`,
:class:`~bufferx_o3d.pipelines.slam.LoopClosingSLAM`, multiway registration, the revisits of
:func:`~bufferx_o3d.pipelines.multi_session.map_sessions` and, between sessions (where the two sides of a
cycle are two trajectories), the consensus of :mod:`bufferx_o3d.pipelines.session_consensus`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Optional, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.transforms import inverse, rotation_error, transform_points


class ClosureConsistencyConfig(BaseModel):
    """Tolerance of the pairwise cycle test and what a closure needs to be accepted alone."""

    model_config = ConfigDict(extra="forbid")

    translation: float = Field(1.0, gt=0, description="metres of cycle error allowed between closures at one place")
    rotation_deg: float = Field(5.0, gt=0, description="degrees of cycle error allowed between closures at one place")
    translation_per_metre: float = Field(
        0.02,
        ge=0,
        description="metres more per metre of odometry path in the cycle (between the two closures' scans): 2 %, "
        "about what LiDAR odometry drifts (KISS-ICP: 0.5-1.5 % on KITTI)",
    )
    rotation_deg_per_metre: float = Field(0.05, ge=0, description="degrees more per metre of odometry path")
    single_min_fitness: float = Field(
        0.5, ge=0, le=1, description="a closure consistent with no other is accepted alone from this fitness on"
    )
    single_min_correspondences: int = Field(
        300, ge=0, description="... and with at least this many corresponding points"
    )


def correction(T_i_j: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A T_i_j B^-1``: where closure ``(i, j)`` says scan ``j``'s side must move (``A``, ``B``: the odometry poses
    of scans ``i`` and ``j``). Between sessions it is the alignment ``T_a_b`` the closure implies; within one
    trajectory, the drift correction. Two correct closures imply the same one, up to odometry drift between them."""
    return A @ T_i_j @ inverse(B)


def disagreement(C_a: np.ndarray, C_b: np.ndarray, p_a: np.ndarray, p_b: np.ndarray) -> tuple[float, float]:
    """``(metres, degrees)`` between two closures' :func:`correction` s, at both closures' scans ``j`` (``p_a``,
    ``p_b``: their positions in odometry): the error of the cycle ``T_i_k (odometry) T_k_l (closure b) T_l_j
    (odometry) T_i_j^-1 (closure a)``, seen from scan ``j`` and from scan ``l``."""
    t = max(float(np.linalg.norm(transform_points(C_a, p[None]) - transform_points(C_b, p[None]))) for p in (p_a, p_b))
    return t, rotation_error(C_a, C_b)


def cycle_error(
    T_a: np.ndarray, T_b: np.ndarray, A_a: np.ndarray, A_b: np.ndarray, B_a: np.ndarray, B_b: np.ndarray
) -> tuple[float, float]:
    """``(metres, degrees)`` by which closures ``a = (i, j)`` and ``b = (k, l)`` disagree through odometry.

    ``T_x`` is closure ``x``'s ``T_i_j``; ``A_x`` the odometry pose of its scan ``i`` and ``B_x`` that of its scan
    ``j`` (the two sides may be two trajectories, or one); see :func:`disagreement`.
    """
    return disagreement(correction(T_a, A_a, B_a), correction(T_b, A_b, B_b), B_a[:3, 3], B_b[:3, 3])


def tolerance(path: float, config: ClosureConsistencyConfig) -> tuple[float, float]:
    """``(metres, degrees)`` of cycle error allowed over ``path`` metres of odometry."""
    return (
        config.translation + config.translation_per_metre * path,
        config.rotation_deg + config.rotation_deg_per_metre * path,
    )


def consistency_matrix(
    corrections: Sequence[np.ndarray],
    positions: Sequence[np.ndarray],
    path: np.ndarray,
    config: ClosureConsistencyConfig,
) -> np.ndarray:
    """``(n, n)`` booleans: which pairs of closures pass the cycle test, from their :func:`correction` s, the
    positions of their scans ``j`` and ``path[a, b]``, the metres of odometry in their cycle
    (:func:`path_between`). The diagonal is True."""
    n = len(corrections)
    ok = np.eye(n, dtype=bool)
    for a in range(n):
        for b in range(a + 1, n):
            ok[a, b] = ok[b, a] = pair_consistent(
                corrections[a], corrections[b], positions[a], positions[b], float(path[a, b]), config
            )
    return ok


def pair_consistent(
    C_a: np.ndarray, C_b: np.ndarray, p_a: np.ndarray, p_b: np.ndarray, path: float, config: ClosureConsistencyConfig
) -> bool:
    """The cycle test of two closures: their :func:`disagreement` within the :func:`tolerance` of ``path`` metres
    of odometry in their cycle."""
    t, r = disagreement(C_a, C_b, np.asarray(p_a), np.asarray(p_b))
    t_tol, r_tol = tolerance(path, config)
    return t <= t_tol and r <= r_tol


class ConsistencyMatrix:
    """The pairwise cycle test of closures verified one after another along one trajectory, each pair tested
    once: a closure added is tested against those before it only, so deciding again after every new closure
    costs O(n) tests instead of the O(n^2) of :func:`consistency_matrix` (a one-hour recording with 1,000
    closures: 500,000 tests in all instead of ~170 million). Exact: the odometry poses, path lengths and flagged
    steps of scans already passed do not change, and a step flagged later lies after every closure's scans (the
    odometry checks a scan before its closures are verified); a flagged step that does not recomputes the
    crossings. :attr:`consistent` is ``consistency_matrix(...) & ~crosses(...)`` of the closures added, in order."""

    def __init__(self, config: Optional[ClosureConsistencyConfig] = None) -> None:
        self.config = config or ClosureConsistencyConfig()
        self.closures: list[Any] = []
        self._corrections: list[np.ndarray] = []
        self._positions: list[np.ndarray] = []
        self._lengths: list[tuple[float, float]] = []
        self._steps: set[int] = set()
        self._cycles = np.eye(0, dtype=bool)  # the cycle test alone
        self._crossed = np.zeros((0, 0), dtype=bool)

    @property
    def consistent(self) -> np.ndarray:
        return self._cycles & ~self._crossed

    @property
    def contradicts(self) -> np.ndarray:
        """The pairs whose cycle test fails through odometry that is trusted (not crossing an untrusted step)."""
        return ~self._cycles & ~self._crossed

    def add(
        self,
        closures: Sequence[Any],
        poses: Sequence[np.ndarray],
        lengths: Sequence[float],
        untrusted: Sequence[int] = (),
    ) -> None:
        """Append ``closures`` (``i``, ``j`` index ``poses``, the odometry, and ``lengths``, its path length at
        each pose), tested against every closure added before and each other; ``untrusted``: the odometry steps
        not to be believed so far (:func:`select_consistent`)."""
        n0 = len(self.closures)
        for c in closures:
            self.closures.append(c)
            self._corrections.append(correction(c.T_i_j, poses[c.i], poses[c.j]))
            self._positions.append(np.asarray(poses[c.j][:3, 3], dtype=np.float64))
            self._lengths.append((float(lengths[c.i]), float(lengths[c.j])))
        n = len(self.closures)
        cycles = np.eye(n, dtype=bool)
        cycles[:n0, :n0] = self._cycles
        for b in range(n0, n):
            for a in range(b):
                (ia, ja), (ib, jb) = self._lengths[a], self._lengths[b]  # path_between's two sides
                cycles[a, b] = cycles[b, a] = pair_consistent(
                    self._corrections[a],
                    self._corrections[b],
                    self._positions[a],
                    self._positions[b],
                    abs(ia - ib) + abs(ja - jb),
                    self.config,
                )
        self._cycles = cycles
        new_steps = set(int(s) for s in untrusted) - self._steps
        self._steps |= new_steps
        last = max((max(c.i, c.j) for c in self.closures[:n0]), default=-1)
        if any(s <= last for s in new_steps):  # a step inside the earlier closures' cycles: test every pair again
            self._crossed = crosses(self.closures, sorted(self._steps))
        else:  # the new closures' pairs only, beside the earlier pairs' as they were
            crossed = crosses(self.closures, sorted(self._steps), since=n0)
            crossed[:n0, :n0] = self._crossed
            self._crossed = crossed


def maximal_cliques(consistent: np.ndarray) -> list[list[int]]:
    """Every maximal set of mutually consistent closures (Bron-Kerbosch with pivoting), each sorted."""
    n = len(consistent)
    neighbours = [set(np.flatnonzero(consistent[v])) - {v} for v in range(n)]
    out: list[list[int]] = []

    def expand(r: set, p: set, x: set) -> None:
        if not p and not x:
            out.append(sorted(r))
            return
        pivot = max(p | x, key=lambda u: len(neighbours[u] & p))
        for v in list(p - neighbours[pivot]):
            expand(r | {v}, p & neighbours[v], x & neighbours[v])
            p = p - {v}
            x = x | {v}

    if n:
        expand(set(), set(range(n)), set())
    return out


def path_between(
    lengths_a: Sequence[float], lengths_b: Sequence[float], chains_a: Optional[Sequence[Any]] = None
) -> np.ndarray:
    """``path[a, b]``: metres of odometry in the cycle of closures ``a`` and ``b``, from the path length at each
    closure's scan ``i`` (``lengths_a``) and scan ``j`` (``lengths_b``). Where ``chains_a`` says two scans ``i``
    lie on different trajectories (no odometry between them: two sessions of a map), the ``j`` side's path
    counts twice instead."""
    la, lb = np.asarray(lengths_a, dtype=float), np.asarray(lengths_b, dtype=float)
    side_b = np.abs(lb[:, None] - lb[None, :])
    side_a = np.abs(la[:, None] - la[None, :])
    if chains_a is not None:
        chains = np.asarray(chains_a)
        side_a = np.where(chains[:, None] == chains[None, :], side_a, side_b)
    return side_a + side_b


def select_consistent(
    closures: Sequence[Any],
    poses: Sequence[np.ndarray],
    lengths: Sequence[float],
    config: Optional[ClosureConsistencyConfig] = None,
    untrusted: Sequence[int] = (),
    matrix: Optional["ConsistencyMatrix"] = None,
) -> list[Any]:
    """The closures of one trajectory (``i`` and ``j`` index ``poses``, its odometry, and ``lengths``, the path
    length at each pose) with the decision of this module: those already rejected stay rejected; of the
    others (verified), the largest mutually consistent set is accepted, or, when no two agree, the most
    confident closure alone if it is confident enough. The rest are returned rejected, with the reason.

    ``untrusted``: odometry steps (step ``k`` from pose ``k - 1`` to pose ``k``) that are not to be believed (the
    odometry's own check flagged them and could not repair them). Two closures whose cycle runs through such a
    step cannot vouch for each other: their agreement would rest on odometry known to be wrong. Nor can they
    contradict each other, so a further mutually consistent set from two places or more, which the closures
    accepted cannot judge, is accepted too (:func:`choose`): the closures beyond an odometry failure are the ones
    that repair it.

    ``matrix``: a :class:`ConsistencyMatrix` that holds ``closures`` in this order, already tested (the
    incremental use: :class:`~bufferx_o3d.pipelines.slam.LoopClosingSLAM` decides again after every closure);
    without it every pair is tested here."""
    cfg = config or ClosureConsistencyConfig()
    verified = [k for k, c in enumerate(closures) if c.accepted]
    out = list(closures)
    if not verified:
        return out
    chosen = [closures[k] for k in verified]
    if matrix is not None:
        if len(matrix.closures) != len(closures) or any(a is not b for a, b in zip(matrix.closures, closures)):
            raise ValueError("select_consistent: the matrix holds other closures than those given")
        consistent = matrix.consistent[np.ix_(verified, verified)]
        contradicts = matrix.contradicts[np.ix_(verified, verified)]
    else:
        cycles = consistency_matrix(
            [correction(c.T_i_j, poses[c.i], poses[c.j]) for c in chosen],
            [poses[c.j][:3, 3] for c in chosen],
            path_between([lengths[c.i] for c in chosen], [lengths[c.j] for c in chosen]),
            cfg,
        )
        crossed = crosses(chosen, untrusted)
        consistent, contradicts = cycles & ~crossed, ~cycles & ~crossed
    keep, reasons = choose(chosen, consistent, cfg, contradicts)
    for idx, k in enumerate(verified):
        if idx not in keep:
            out[k] = replace(closures[k], accepted=False, reason=reasons[idx])
    return out


def crosses(closures: Sequence[Any], steps: Sequence[int], since: int = 0) -> np.ndarray:
    """``(n, n)`` booleans: whether the cycle of two closures (odometry from scan ``i`` to ``k`` and from ``j`` to
    ``l``) runs through one of the odometry ``steps`` (step ``s`` joins poses ``s - 1`` and ``s``); ``since``: only
    the pairs with a closure from that index on are tested (the others left False)."""
    n = len(closures)
    steps = np.asarray(sorted(steps), dtype=np.int64)
    out = np.zeros((n, n), dtype=bool)
    if not len(steps):
        return out

    def any_in(lo: int, hi: int) -> bool:  # a step s with lo < s <= hi
        return bool(np.searchsorted(steps, hi, side="right") > np.searchsorted(steps, lo, side="right"))

    for b in range(max(since, 1), n):
        for a in range(b):
            ca, cb = closures[a], closures[b]
            hit = any_in(min(ca.i, cb.i), max(ca.i, cb.i)) or any_in(min(ca.j, cb.j), max(ca.j, cb.j))
            out[a, b] = out[b, a] = hit
    return out


def distinct_places(closures: Sequence[Any], group: Sequence[int]) -> int:
    """How many independent places back a ``group`` of closures: distinct scans ``i`` and distinct scans ``j``,
    whichever are fewer."""
    return min(len({closures[k].i for k in group}), len({closures[k].j for k in group}))


def choose(
    closures: Sequence[Any],
    consistent: np.ndarray,
    config: ClosureConsistencyConfig,
    contradicts: Optional[np.ndarray] = None,
) -> tuple[set[int], dict[int, str]]:
    """Indices of the accepted closures among verified ``closures`` with their ``consistent`` matrix, and the
    reason for each of the others.

    ``contradicts``: the pairs whose cycle test failed through trusted odometry (the others that are not
    ``consistent`` cross a step not trusted: neither proven nor refuted). With it, after the best set, the best
    mutually consistent set from two places or more among the closures no accepted one contradicts is accepted
    too, and so on: beyond an odometry failure the closures accepted before cannot judge the later ones."""

    def rank(g: Sequence[int]) -> tuple:
        # distinct places first: one keyframe that a wrong registration matches to several neighbouring scans, or
        # several keyframes to one scan, backs a set once (a repetitive scene's look-alike), then size and fitness
        return distinct_places(closures, g), len(g), sum(closures[k].fitness for k in g)

    best = max(maximal_cliques(consistent), key=rank)
    if distinct_places(closures, best) >= 2:
        accepted = set(best)
        while contradicts is not None:
            free = [k for k in range(len(closures)) if k not in accepted and not contradicts[k, sorted(accepted)].any()]
            if not free:
                break
            group = [
                free[v]
                for v in max(maximal_cliques(consistent[np.ix_(free, free)]), key=lambda g: rank([free[v] for v in g]))
            ]
            if distinct_places(closures, group) < 2:
                break
            accepted |= set(group)
        why = f"not consistent with the {len(accepted)} mutually consistent closures accepted (PCM)"
        return accepted, {k: why for k in range(len(closures)) if k not in accepted}
    confident = [
        k
        for k, c in enumerate(closures)
        if c.fitness >= config.single_min_fitness and c.num_correspondences >= config.single_min_correspondences
    ]
    weak = (
        f"consistent with no other closure, and alone it would need fitness >= {config.single_min_fitness} and "
        f">= {config.single_min_correspondences} correspondences"
    )
    reasons = {k: weak for k in range(len(closures))}
    if not confident:
        return set(), reasons
    top = max(confident, key=lambda k: (closures[k].fitness, closures[k].num_correspondences))
    for k in confident:
        reasons[k] = "consistent with no other closure, and a more confident one is accepted alone"
    return {top}, reasons
