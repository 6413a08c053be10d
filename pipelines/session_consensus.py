"""Consensus of inter-session closures: which closures agree on a session's alignment, and how many places back them.

Each accepted closure between a map keyframe and a session scan implies the session's alignment. Closures agree
when their alignments put the session's scans in the same place, within a tolerance that grows with the odometry
path between them: the pairwise cycle test of :mod:`.closure_consistency`, with the map's and the session's
odometry as the two sides of the cycle. Of the sets of mutually agreeing closures (maximal cliques, as in PCM),
the one backed by the most distinct places wins, and a session is merged only when that
group holds ``min_consensus`` places more than ``consensus_place_separation`` apart on both sides
(:func:`bufferx_o3d.pipelines.multi_session.map_sessions` and ``align_sessions``). The tolerances are a
:class:`.closure_consistency.ClosureConsistencyConfig` (``MultiSessionConfig.consensus``); its ``single_*`` fields
are not read here, since no session is merged on one closure.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .closure_consistency import ClosureConsistencyConfig, consistency_matrix, maximal_cliques, path_between
from .loop_closure import LoopClosure


def place_consensus(
    closures: Sequence[LoopClosure],
    T: Sequence[np.ndarray],
    places: Sequence[tuple[int, float, float]],
    at: Sequence[tuple[np.ndarray, np.ndarray]],
    rule: ClosureConsistencyConfig,
    separation: float,
) -> tuple[list[int], int]:
    """The consensus test of ``map_sessions`` and ``align_sessions``: ``(group, places)``, the
    :func:`agreeing_group` of the closures under the cycle test's tolerances ``rule``, and how many places more
    than ``separation`` apart back it (:func:`support`; ``MultiSessionConfig.place_separation`` gives it)."""
    group = agreeing_group(closures, T, places, at, rule, separation)
    return group, support(closures, group, at, separation)


def agreeing_group(
    closures: Sequence[LoopClosure],
    T: Sequence[np.ndarray],
    places: Sequence[tuple[int, float, float]],
    at: Sequence[tuple[np.ndarray, np.ndarray]],
    rule: ClosureConsistencyConfig,
    separation: float = 0.0,
) -> list[int]:
    """Indices of the set of mutually agreeing closures that is backed by the most places (:func:`support` at
    ``separation``; ties: the larger set, then the higher total fitness).

    Two closures agree when their implied alignments ``T`` pass the cycle test of
    :func:`.closure_consistency.consistency_matrix`: at both closures' places in the session, they put the scan
    within ``rule.translation`` (and their rotations within ``rule.rotation_deg``) of each other, plus
    ``rule.translation_per_metre`` (``rule.rotation_deg_per_metre``) times the odometry path between the two
    places, on the session's side and on the map's. ``places[k] = (map session, map path length, session
    path length)`` and ``at[k] = (map keyframe position, session scan position in the session's odometry frame)``
    of closure ``k``.
    """
    if not closures:
        return []
    path = path_between([p[1] for p in places], [p[2] for p in places], [p[0] for p in places])
    consistent = consistency_matrix(T, [np.asarray(a[1]) for a in at], path, rule)
    return max(
        maximal_cliques(consistent),
        key=lambda g: (support(closures, g, at, separation), len(g), sum(closures[k].fitness for k in g)),
    )


def support(
    closures: Sequence[LoopClosure],
    group: Sequence[int],
    at: Optional[Sequence[tuple[np.ndarray, np.ndarray]]] = None,
    separation: float = 0.0,
) -> int:
    """How many independent places back a group of closures.

    Without positions: distinct map keyframes and distinct session scans, whichever are fewer (one map keyframe
    that a wrong registration matches to several neighbouring scans backs the alignment once). With
    ``at[k] = (map keyframe position in the map frame, session scan position in the session's odometry frame)``
    of closure ``k``: the most closures of greedy selections along the session's path (one from each closure on)
    in which every two lie more than ``separation`` metres apart on both sides. Closures a few metres apart see mostly the same geometry, and
    their agreement is no test of the alignment: a look-alike street of another scene passes it along its
    whole length (measured: 25 m). Closures further apart agree only when both trajectories' odometry between
    them says the same (the consensus test allows for its drift), which a wrong alignment passes only where the
    two scenes look alike over that distance."""
    if at is None:
        return min(len({closures[k].i for k in group}), len({closures[k].j for k in group}))

    def apart(a: int, b: int) -> bool:
        return (
            closures[a].i != closures[b].i
            and closures[a].j != closures[b].j
            and np.linalg.norm(at[a][0] - at[b][0]) > separation
            and np.linalg.norm(at[a][1] - at[b][1]) > separation
        )

    order = sorted(group, key=lambda k: closures[k].j)  # along the session's path
    best = 0
    for first in order:  # a greedy selection from every start: two places are found whenever two exist
        chosen = [first]
        for k in order:
            if all(apart(k, c) for c in chosen):
                chosen.append(k)
        best = max(best, len(chosen))
    return best


def span(group: Sequence[int], at: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
    """The largest distance between two closures of a group, the smaller of the map side and the session side."""
    return max(
        (min(np.linalg.norm(at[a][0] - at[b][0]), np.linalg.norm(at[a][1] - at[b][1])) for a in group for b in group),
        default=0.0,
    )
