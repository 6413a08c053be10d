"""A GTSAM pose graph with robust between factors, batch (LM) or incremental (iSAM2), exportable to Open3D.

Nodes are poses ``T_world_node``; an edge ``(i, j, T_i_j)`` says frame ``j`` seen from frame ``i``
(what registering scan ``j`` onto scan ``i`` returns). Odometry edges are trusted Gaussian factors;
loop closures are robust, so a wrong closure that slipped past verification is down-weighted instead
of bending the whole map. Three optimizers:

* ``lm`` (default): Levenberg-Marquardt with an M-estimator (``loop_kernel``, Cauchy by default) on
  each closure. Cauchy keeps pulling on a correct closure far from the drifted odometry estimate
  while a grossly wrong one ends with weight ~0. Redescending kernels (Geman-McClure, DCS) instead
  start by ignoring every closure whose residual at the initial estimate is many sigmas, i.e. most
  correct closures after long drift.
* ``gnc``: graduated non-convexity around LM (GTSAM's ``GncLMOptimizer``, Geman-McClure, odometry as
  known inliers). It starts from plain least squares, which a single gross outlier between far-apart
  scans can bend so much that GNC then keeps it and drops the correct closures (seen on a simulated
  drive with loose odometry noise), so it is not the default.
* ``isam2``: incremental smoothing with the same M-estimators, for graphs that grow scan by scan.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional, Sequence

import numpy as np
import open3d as o3d
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.optional import require
from bufferx_o3d.transforms import as_transform, relative_pose

gtsam = require("gtsam", "bufferx_o3d.pipelines.pose_graph")

Kernel = Literal["none", "huber", "cauchy", "geman_mcclure", "dcs"]
EdgeKind = Literal["odometry", "loop"]


class EdgeNoise(BaseModel):
    """Standard deviations of an edge: rotation (degrees, per axis) and translation (metres, per axis)."""

    model_config = ConfigDict(extra="forbid")

    rotation_deg: float = Field(gt=0)
    translation: float = Field(gt=0)

    def information(self) -> np.ndarray:
        """6x6 information matrix, rotation first (GTSAM Pose3 and Open3D order)."""
        r = np.radians(self.rotation_deg)
        return np.diag([1 / r**2] * 3 + [1 / self.translation**2] * 3)


class PoseGraphConfig(BaseModel):
    """Noise, robust kernels and the optimizer."""

    model_config = ConfigDict(extra="forbid")

    optimizer: Literal["lm", "gnc", "isam2"] = "lm"
    odometry_noise: EdgeNoise = EdgeNoise(rotation_deg=0.5, translation=0.05)
    loop_noise: EdgeNoise = EdgeNoise(rotation_deg=1.0, translation=0.1)
    untrusted_odometry_noise: EdgeNoise = Field(
        EdgeNoise(rotation_deg=60.0, translation=10.0),
        description="an odometry step its own check flagged and could not repair: looser than the failures a "
        "missed fast turn leaves (11-36 deg, 2-4 m), so where closures reach beyond it they, not the step, place "
        "what follows (a walk failed by 20 deg: 0.016 m off the truth after the closures, 0.13 m at 30 deg / 3 m); "
        "where none does, the step alone holds it as it was",
    )
    loop_kernel: Kernel = Field("cauchy", description="M-estimator on loop closures for 'lm' and 'isam2'")
    kernel_threshold: float = Field(
        3.0, gt=0, description="kernel width in whitened units (standard deviations of the edge noise)"
    )
    gnc_inlier_probability: float = Field(
        0.99, gt=0, lt=1, description="'gnc': closures within this chi-square quantile (6 dof) count as inliers"
    )
    max_iterations: int = Field(100, ge=1, description="LM iterations")
    relinearize_threshold: float = Field(0.01, gt=0, description="iSAM2 relinearization threshold")
    isam2_iterations: int = Field(10, ge=1, description="iSAM2 updates per optimize() while the estimate moves")


@dataclass
class Edge:
    """One between factor as the graph holds it (``factor``: its index in the GTSAM graph)."""

    i: int
    j: int
    T_i_j: np.ndarray
    information: np.ndarray
    kind: EdgeKind
    factor: int


def _mestimator(kernel: Kernel, c: float):
    m = gtsam.noiseModel.mEstimator
    return {"huber": m.Huber, "cauchy": m.Cauchy, "geman_mcclure": m.GemanMcClure, "dcs": m.DCS}[kernel].Create(c)


def _sqrt_information(information: np.ndarray) -> np.ndarray:
    return np.linalg.cholesky((information + information.T) / 2).T


class PoseGraph:
    """Add nodes and edges, then :meth:`optimize`; with ``optimizer='isam2'`` each call is incremental."""

    def __init__(self, config: Optional[PoseGraphConfig] = None) -> None:
        self.config = config or PoseGraphConfig()
        self._initial: dict[int, np.ndarray] = {}
        self._estimate: dict[int, np.ndarray] = {}
        self._trusted: list[int] = []  # factor indices GNC must keep (priors, odometry)
        self._anchored = False
        self._gnc_weights: Optional[np.ndarray] = None
        self.edges: list[Edge] = []
        self._graph = gtsam.NonlinearFactorGraph()
        self._pending_graph = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._pending_removals: list[int] = []
        self._isam: Optional[gtsam.ISAM2] = None
        if self.config.optimizer == "isam2":
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(self.config.relinearize_threshold)
            params.relinearizeSkip = 1
            self._isam = gtsam.ISAM2(params)

    @classmethod
    def from_odometry(
        cls, poses, closures=(), config: Optional[PoseGraphConfig] = None, untrusted: Sequence[int] = ()
    ) -> "PoseGraph":
        """A graph of one trajectory: nodes at the odometry ``poses`` (the first fixed), an odometry edge between
        consecutive ones and a loop edge for each accepted closure (anything with ``i``, ``j``, ``T_i_j`` and
        ``accepted``, such as :class:`~bufferx_o3d.pipelines.loop_closure.LoopClosure`); not yet optimized.
        ``untrusted``: odometry steps (step ``k`` joins poses ``k - 1`` and ``k``) held with
        ``untrusted_odometry_noise``."""
        graph = cls(config)
        steps = set(int(s) for s in untrusted)
        for k, T in enumerate(poses):
            graph.add_node(k, T, fixed=k == 0)
            if k:
                graph.add_edge(k - 1, k, relative_pose(T, poses[k - 1]), trusted=k not in steps)
        for c in closures:
            if c.accepted:
                graph.add_edge(c.i, c.j, c.T_i_j, kind="loop")
        return graph

    def add_node(self, node: int, initial_pose: np.ndarray, fixed: bool = False) -> None:
        """Add a node with its initial ``T_world_node``; ``fixed`` anchors it with a tight prior."""
        node = int(node)
        if node in self._initial:
            raise ValueError(f"node {node} already exists")
        T = as_transform(initial_pose, name=f"initial pose of node {node}")
        self._initial[node] = T
        self._estimate[node] = T
        self._pending_values.insert(node, gtsam.Pose3(T))
        if fixed:
            self._anchored = True
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.full(6, 1e-6))
            self._trusted.append(self._add_factor(gtsam.PriorFactorPose3(node, gtsam.Pose3(T), noise)))

    def add_edge(
        self,
        i: int,
        j: int,
        T_i_j: np.ndarray,
        kind: EdgeKind = "odometry",
        information: Optional[np.ndarray] = None,
        trusted: bool = True,
    ) -> Edge:
        """Add the measurement ``T_i_j`` (pose of ``j`` in frame ``i``) between two existing nodes.

        ``information`` (6x6, rotation first) defaults to the config's noise for ``kind``; for an odometry step
        that is not ``trusted`` (its check flagged it and could not repair it), ``untrusted_odometry_noise``.
        """
        for node in (i, j):
            if node not in self._initial:
                raise ValueError(f"edge ({i}, {j}): node {node} does not exist; add_node first")
        if i == j:
            raise ValueError(f"edge ({i}, {j}) connects a node to itself")
        cfg = self.config
        if information is None:
            odometry = cfg.odometry_noise if trusted else cfg.untrusted_odometry_noise
            information = (odometry if kind == "odometry" else cfg.loop_noise).information()
        info = np.asarray(information, dtype=np.float64)
        if info.shape != (6, 6) or not np.isfinite(info).all():
            raise ValueError(f"edge ({i}, {j}): information must be a finite 6x6 matrix, got shape {info.shape}")
        if np.linalg.eigvalsh((info + info.T) / 2).min() <= 0:
            raise ValueError(f"edge ({i}, {j}): information matrix is not positive definite")
        T = as_transform(T_i_j, name=f"edge ({i}, {j})")
        noise = gtsam.noiseModel.Gaussian.Information((info + info.T) / 2)
        if kind == "loop" and cfg.optimizer != "gnc" and cfg.loop_kernel != "none":
            noise = gtsam.noiseModel.Robust.Create(_mestimator(cfg.loop_kernel, cfg.kernel_threshold), noise)
        factor = self._add_factor(gtsam.BetweenFactorPose3(int(i), int(j), gtsam.Pose3(T), noise))
        if kind == "odometry":
            self._trusted.append(factor)
        edge = Edge(int(i), int(j), T, info, kind, factor)
        self.edges.append(edge)
        return edge

    def remove_edge(self, edge: Edge) -> None:
        """Take a loop closure out of the graph (a closure the consistency test no longer keeps); the next
        :meth:`optimize` runs without it. Odometry edges stay."""
        if edge.kind != "loop":
            raise ValueError(f"edge ({edge.i}, {edge.j}) is odometry; only loop closures can be removed")
        if edge not in self.edges:
            raise ValueError(f"edge ({edge.i}, {edge.j}) is not in the graph")
        self.edges.remove(edge)
        self._graph.remove(edge.factor)  # the slot stays (null), so the other factors keep their indices
        self._pending_removals.append(edge.factor)

    def _add_factor(self, factor) -> int:
        self._graph.add(factor)
        self._pending_graph.add(factor)
        return self._graph.size() - 1

    def optimize(self) -> dict[int, np.ndarray]:
        """Optimize and return ``{node: T_world_node}`` (also kept as :attr:`poses`)."""
        if not self._initial:
            raise ValueError("the pose graph has no nodes")
        if not self._anchored:
            raise ValueError("no node is fixed: add one node with fixed=True to anchor the graph")
        if self._isam is not None:
            result = self._optimize_isam2()
        else:
            values = gtsam.Values()
            for node, T in self._estimate.items():
                values.insert(node, gtsam.Pose3(T))
            lm = gtsam.LevenbergMarquardtParams()
            lm.setMaxIterations(self.config.max_iterations)
            kept = [k for k in range(self._graph.size()) if self._graph.exists(k)]
            if self.config.optimizer == "gnc" and len(kept) > len(self._trusted):
                compact = gtsam.NonlinearFactorGraph()  # GNC wants no removed (null) factors
                for k in kept:
                    compact.add(self._graph.at(k))
                position = {k: n for n, k in enumerate(kept)}
                params = gtsam.GncLMParams(lm)
                params.setLossType(gtsam.GncLossType.GM)
                params.setKnownInliers([position[k] for k in self._trusted])
                gnc = gtsam.GncLMOptimizer(compact, values, params)
                gnc.setInlierCostThresholdsAtProbability(self.config.gnc_inlier_probability)
                result = gnc.optimize()
                self._gnc_weights = np.zeros(self._graph.size())
                self._gnc_weights[kept] = np.asarray(gnc.getWeights())
            else:
                result = gtsam.LevenbergMarquardtOptimizer(self._graph, values, lm).optimize()
                self._gnc_weights = None
        self._pending_graph = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._pending_removals = []
        self._estimate = {node: result.atPose3(node).matrix() for node in self._initial}
        return self.poses

    def _optimize_isam2(self) -> gtsam.Values:
        self._isam.update(self._pending_graph, self._pending_values, self._pending_removals)
        result = self._isam.calculateEstimate()
        for _ in range(self.config.isam2_iterations - 1):
            self._isam.update()
            new = self._isam.calculateEstimate()
            moved = max(
                np.abs(gtsam.Pose3.Logmap(result.atPose3(n).between(new.atPose3(n)))).max() for n in self._initial
            )
            result = new
            if moved < 1e-6:
                break
        return result

    @property
    def poses(self) -> dict[int, np.ndarray]:
        """Current estimate ``{node: T_world_node}`` (the initial poses before any optimization)."""
        return {node: T.copy() for node, T in self._estimate.items()}

    def edge_weight(self, edge: Edge) -> float:
        """How much ``edge`` counts at the current estimate: 1 for odometry, the robust weight for a closure.

        For ``gnc`` it is GNC's final weight; otherwise the M-estimator's weight of the whitened
        residual. Near 0 means the optimizer has rejected the closure as an outlier.
        """
        if edge.kind == "odometry":
            return 1.0
        if self.config.optimizer == "gnc":
            if self._gnc_weights is None:
                raise ValueError("run optimize() first: GNC weights exist only after an optimization")
            return float(self._gnc_weights[edge.factor])
        if self.config.loop_kernel == "none":
            return 1.0
        T_i, T_j = gtsam.Pose3(self._estimate[edge.i]), gtsam.Pose3(self._estimate[edge.j])
        error = gtsam.Pose3.Logmap(gtsam.Pose3(edge.T_i_j).between(T_i.between(T_j)))
        whitened = float(np.linalg.norm(_sqrt_information(edge.information) @ error))
        return float(_mestimator(self.config.loop_kernel, self.config.kernel_threshold).weight(whitened))

    def to_open3d(self) -> o3d.pipelines.registration.PoseGraph:
        """The graph as an Open3D ``PoseGraph`` at the current estimate; nodes are numbered in insertion order.

        Open3D's edge ``(source, target, T)`` maps the source node's points into the target node's
        frame, so our ``(i, j, T_i_j)`` becomes ``(source=j, target=i, T_i_j)``; loop closures are
        marked ``uncertain`` (Open3D's line process may prune them), odometry edges are not.
        """
        index = {node: k for k, node in enumerate(self._initial)}
        graph = o3d.pipelines.registration.PoseGraph()
        for node in self._initial:
            graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(self._estimate[node]))
        for e in self.edges:
            graph.edges.append(
                o3d.pipelines.registration.PoseGraphEdge(
                    index[e.j], index[e.i], e.T_i_j, e.information, uncertain=e.kind == "loop"
                )
            )
        return graph

    def write(self, path: str | Path) -> Path:
        """Write the Open3D export with ``o3d.io.write_pose_graph`` (``.json``)."""
        p = Path(path)
        if p.suffix.lower() != ".json":
            raise ValueError(f"{p}: Open3D writes pose graphs as .json")
        p.parent.mkdir(parents=True, exist_ok=True)
        o3d.io.write_pose_graph(str(p), self.to_open3d())
        if not p.exists():
            raise OSError(f"Open3D could not write the pose graph to {p}")
        return p
