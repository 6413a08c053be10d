"""Multiway registration: many scans -> odometry and loop-closure edges -> robust pose graph -> one map.

Open3D's multiway-registration tutorial, with global registration (BUFFER-X by default) in place of
ICP-from-identity, so consecutive scans need no initial alignment:

1. odometry edges: each consecutive pair ``(k, k+1)`` registered globally and refined;
2. loop-closure edges: non-adjacent pairs near each other under the chained odometry, verified by
   global registration + refinement + the rejection tests of :mod:`bufferx_o3d.pipelines.loop_closure`,
   and kept when consistent with each other through the chained odometry
   (:mod:`bufferx_o3d.pipelines.closure_consistency`, as in every loop-closing pipeline);
3. a GTSAM pose graph, robust on the closures (Cauchy kernel, LM), optimized;
4. the scans merged into a voxel-downsampled map (:mod:`bufferx_o3d.pipelines.mapping`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.io import as_points
from bufferx_o3d.validation import MIN_POINTS

from .global_registration import GlobalRegistration, default_global_registration
from .loop_closure import (
    LoopClosure,
    LoopClosureConfig,
    find_loop_closures,
    verify_loop_closure,
)
from .pose_graph import EdgeNoise, PoseGraph, PoseGraphConfig
from .refine import refine_registration
from .scale import RegistrationScale, compute_registration_scale


class MultiwayConfig(BaseModel):
    """Pose graph and loop-closure settings; edge noise defaults to the bootstrapped scale."""

    model_config = ConfigDict(extra="forbid")

    pose_graph: PoseGraphConfig = Field(default_factory=PoseGraphConfig)
    loop_closure: LoopClosureConfig = Field(
        # fragments (Open3D's multiway registration) are fused from many views: no sensor origin for the free-space check
        default_factory=lambda: LoopClosureConfig(min_frame_gap=2, min_travel_factor=0.0, max_free_space_violation=None)
    )
    edge_noise: Optional[EdgeNoise] = Field(
        None, description="noise of every registration edge; default: one voxel and 1 degree"
    )


@dataclass
class MultiwayResult:
    """Optimized poses (scan 0 at the origin), the graph, and every verified edge."""

    poses: list[np.ndarray]
    odometry_poses: list[np.ndarray]
    graph: PoseGraph
    odometry: list[LoopClosure]
    closures: list[LoopClosure]
    scale: RegistrationScale


def multiway_registration(
    scans: Sequence[Any],
    global_registration: Optional[GlobalRegistration] = None,
    config: Optional[MultiwayConfig] = None,
) -> MultiwayResult:
    """Register a sequence of scans (each in its own sensor frame) into one frame.

    An odometry pair that fails verification is refined from the identity instead (the scans are
    consecutive, so often close), and its record says so.
    """
    cfg = config or MultiwayConfig()
    register = global_registration or default_global_registration()
    pts = [as_points(s, name=f"scan {k}", min_points=MIN_POINTS) for k, s in enumerate(scans)]
    if len(pts) < 2:
        raise ValueError(f"multiway registration needs at least 2 scans, got {len(pts)}")
    scale = compute_registration_scale(pts[1], pts[0])
    noise = cfg.edge_noise or EdgeNoise(rotation_deg=1.0, translation=scale.voxel_size)
    info = noise.information()

    odometry = []
    for k in range(len(pts) - 1):
        edge = verify_loop_closure(k, k + 1, pts[k], pts[k + 1], scale, register, cfg.loop_closure)
        if not edge.accepted:
            fallback = refine_registration(pts[k + 1], pts[k], np.eye(4), cfg.loop_closure.refinement, scale)
            edge = LoopClosure(
                k,
                k + 1,
                fallback.transformation,
                float(fallback.result.fitness),
                float(fallback.result.inlier_rmse),
                len(fallback.result.correspondence_set),
                False,
                f"global registration rejected ({edge.reason}); refined from identity",
            )
        odometry.append(edge)
    chained = [np.eye(4)]
    for edge in odometry:
        chained.append(chained[-1] @ edge.T_i_j)

    closures = find_loop_closures(pts, chained, scale, register, cfg.loop_closure)
    graph = PoseGraph(cfg.pose_graph)
    for k, T in enumerate(chained):
        graph.add_node(k, T, fixed=k == 0)
    for edge in odometry:
        graph.add_edge(edge.i, edge.j, edge.T_i_j, kind="odometry", information=info)
    for c in closures:
        if c.accepted:
            graph.add_edge(c.i, c.j, c.T_i_j, kind="loop", information=info)
    estimate = graph.optimize()
    return MultiwayResult([estimate[k] for k in range(len(pts))], chained, graph, odometry, closures, scale)
