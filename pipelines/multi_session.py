"""Multi-session mapping: align two sessions of the same place with no initial guess between them.

Each session brings its scans and its own odometry (frame: its first scan). Keyframes of session B
are registered against keyframes of session A by global registration (BUFFER-X: no initial guess,
different sensors allowed) and verified by refinement, fitness and correspondence count. Every
accepted closure implies an alignment ``T_a_b`` (B's odometry frame in A's); the largest group of
closures that agree on it is the consensus, which seeds the merged pose graph. All accepted
closures then enter that graph as robust factors, with both sessions' odometry, and the
optimization places B in A's frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.io import as_points
from bufferx_o3d.transforms import as_transform, inverse, relative_pose, rotation_error, translation_error

from .global_registration import GlobalRegistration, default_global_registration
from .loop_closure import (
    LoopClosure,
    LoopClosureConfig,
    verify_loop_closure,
)
from .pose_graph import PoseGraph, PoseGraphConfig
from .scale import RegistrationScale, compute_registration_scale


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
        self.scans = [as_points(s, name=f"scan {k}", min_points=10) for k, s in enumerate(self.scans)]
        self.poses = [as_transform(T, name=f"pose {k}") for k, T in enumerate(self.poses)]


class MultiSessionConfig(BaseModel):
    """Keyframe budget, rejection tests and consensus tolerances."""

    model_config = ConfigDict(extra="forbid")

    keyframes_per_session: int = Field(5, ge=1, description="evenly spaced scans per session tried pairwise")
    loop_closure: LoopClosureConfig = Field(default_factory=LoopClosureConfig)
    pose_graph: PoseGraphConfig = Field(default_factory=PoseGraphConfig)
    consensus_translation: float = Field(1.0, gt=0, description="metres two alignments may differ and agree")
    consensus_rotation_deg: float = Field(5.0, gt=0)
    min_consensus: int = Field(2, ge=1, description="closures that must agree on the alignment")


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


def keyframes(n: int, k: int) -> list[int]:
    """``k`` evenly spaced indices of ``n`` scans (all of them when ``k >= n``)."""
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, min(k, n))})


def implied_alignment(a: Session, b: Session, closure: LoopClosure) -> np.ndarray:
    """``T_a_b`` implied by a closure between A's scan ``i`` and B's scan ``j``."""
    return a.poses[closure.i] @ closure.T_i_j @ inverse(b.poses[closure.j])


def largest_consensus(
    a: Session, b: Session, closures: Sequence[LoopClosure], translation: float, rotation_deg: float
) -> list[LoopClosure]:
    """The closures agreeing with the best-supported alignment (ties: higher total fitness)."""
    if not closures:
        return []
    T = [implied_alignment(a, b, c) for c in closures]
    groups = [
        [
            c
            for c, Tc in zip(closures, T)
            if translation_error(Th, Tc) <= translation and rotation_error(Th, Tc) <= rotation_deg
        ]
        for Th in T
    ]
    return max(groups, key=lambda g: (len(g), sum(c.fitness for c in g)))


def align_sessions(
    a: Session,
    b: Session,
    global_registration: Optional[GlobalRegistration] = None,
    config: Optional[MultiSessionConfig] = None,
) -> MultiSessionResult:
    """Find inter-session closures, agree on an alignment, and optimize the merged pose graph."""
    cfg = config or MultiSessionConfig()
    register = global_registration or default_global_registration()
    keys_a = keyframes(len(a.scans), cfg.keyframes_per_session)
    keys_b = keyframes(len(b.scans), cfg.keyframes_per_session)
    scale = compute_registration_scale(b.scans[keys_b[0]], a.scans[keys_a[0]])
    closures = [
        verify_loop_closure(i, j, a.scans[i], b.scans[j], scale, register, cfg.loop_closure)
        for i in keys_a
        for j in keys_b
    ]
    accepted = [c for c in closures if c.accepted]
    consensus = largest_consensus(a, b, accepted, cfg.consensus_translation, cfg.consensus_rotation_deg)
    if len(consensus) < cfg.min_consensus:
        reasons = "; ".join(f"A{c.i}-B{c.j}: {c.reason}" for c in closures)
        raise SessionAlignmentError(
            f"{len(consensus)} agreeing inter-session closures, {cfg.min_consensus} needed ({reasons})"
        )
    best = max(consensus, key=lambda c: c.fitness)
    T_init = implied_alignment(a, b, best)

    offset = len(a.scans)
    graph = PoseGraph(cfg.pose_graph)
    for k, T in enumerate(a.poses):
        graph.add_node(k, T, fixed=k == 0)
        if k:
            graph.add_edge(k - 1, k, relative_pose(T, a.poses[k - 1]))
    for k, T in enumerate(b.poses):
        graph.add_node(offset + k, T_init @ T)
        if k:
            graph.add_edge(offset + k - 1, offset + k, relative_pose(T, b.poses[k - 1]))
    for c in accepted:
        graph.add_edge(c.i, offset + c.j, c.T_i_j, kind="loop")
    est = graph.optimize()
    poses_a = [est[k] for k in range(offset)]
    poses_b = [est[offset + k] for k in range(len(b.scans))]
    return MultiSessionResult(poses_b[0] @ inverse(b.poses[0]), poses_a, poses_b, closures, consensus, graph, scale)
