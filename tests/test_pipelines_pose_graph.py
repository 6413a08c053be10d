"""GTSAM pose graph: drift correction by a loop closure, robustness to a wrong one, Open3D export."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d.metrics import absolute_trajectory_error
from bufferx_o3d.pipelines.pose_graph import EdgeNoise, PoseGraph, PoseGraphConfig
from bufferx_o3d.transforms import relative_pose


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [x, y, 0.0]
    return T


def _circle(n: int = 40, radius: float = 10.0) -> list[np.ndarray]:
    """A closed drive around a circle: the last pose is next to the first."""
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return [_pose(radius * np.cos(a), radius * np.sin(a), a + np.pi / 2) for a in angles]


def _drifting_odometry(gt: list[np.ndarray], seed: int = 0) -> list[np.ndarray]:
    """Relative motions with a yaw bias and noise, chained: the error grows along the loop."""
    rng = np.random.default_rng(seed)
    out = [gt[0]]
    for a, b in zip(gt[:-1], gt[1:]):
        noise = _pose(*rng.normal(0, 0.02, 2), 0.01 + rng.normal(0, 0.002))
        out.append(out[-1] @ relative_pose(b, a) @ noise)
    return out


def _graph(gt, odom, config, closures=()) -> PoseGraph:
    g = PoseGraph(config)
    for k, T in enumerate(odom):
        g.add_node(k, T, fixed=k == 0)
        if k:
            g.add_edge(k - 1, k, relative_pose(T, odom[k - 1]))
    for i, j, T in closures:
        g.add_edge(i, j, T, kind="loop")
    return g


def _ate(g: PoseGraph, gt) -> float:
    poses = g.poses
    return absolute_trajectory_error([poses[k] for k in range(len(gt))], gt)


@pytest.mark.parametrize("optimizer", ["gnc", "lm", "isam2"])
def test_loop_closure_removes_drift_and_survives_a_wrong_closure(optimizer: str) -> None:
    gt = _circle()
    odom = _drifting_odometry(gt)
    n = len(gt)
    ate_odometry = absolute_trajectory_error(odom, gt)
    correct = [(0, n - 1, relative_pose(gt[n - 1], gt[0])), (1, n - 2, relative_pose(gt[n - 2], gt[1]))]
    wrong = (5, 25, _pose(3.0, -2.0, 0.8))  # two far-apart poses claimed to be 3.6 m / 46 deg apart

    cfg = PoseGraphConfig(optimizer=optimizer)
    g = _graph(gt, odom, cfg, correct)
    g.optimize()
    ate_closed = _ate(g, gt)
    assert ate_odometry > 1.0
    assert ate_closed < 0.25 * ate_odometry

    g_wrong = _graph(gt, odom, cfg, correct + [wrong])
    g_wrong.optimize()
    assert _ate(g_wrong, gt) < 1.2 * ate_closed + 0.05
    weights = {(e.i, e.j): g_wrong.edge_weight(e) for e in g_wrong.edges if e.kind == "loop"}
    assert weights[(5, 25)] < 0.01
    assert min(weights[(0, n - 1)], weights[(1, n - 2)]) > 0.1


@pytest.mark.parametrize("optimizer", ["gnc", "lm", "isam2"])
def test_a_removed_closure_no_longer_acts(optimizer: str) -> None:
    """A closure that the consistency test drops later (LoopClosingSLAM) leaves the graph: without a robust
    kernel (lm, isam2) it bends the map while in, and with every optimizer the map is as without it once removed."""
    gt = _circle()
    odom = _drifting_odometry(gt)
    n = len(gt)
    correct = (0, n - 1, relative_pose(gt[n - 1], gt[0]))
    cfg = PoseGraphConfig(optimizer=optimizer, loop_kernel="none")
    reference = _graph(gt, odom, cfg, [correct])
    reference.optimize()
    g = _graph(gt, odom, cfg, [correct])
    wrong = g.add_edge(5, 25, _pose(3.0, -2.0, 0.8), kind="loop")
    g.optimize()
    bent = _ate(g, gt)
    g.remove_edge(wrong)
    g.optimize()
    assert [(e.i, e.j) for e in g.edges if e.kind == "loop"] == [(0, n - 1)]
    if optimizer != "gnc":  # GNC weighs the wrong closure down by itself
        assert _ate(g, gt) < 0.5 * bent, (bent, _ate(g, gt))
    assert _ate(g, gt) == pytest.approx(_ate(reference, gt), abs=0.01)
    with pytest.raises(ValueError, match="odometry"):
        g.remove_edge(g.edges[0])
    with pytest.raises(ValueError, match="not in the graph"):
        g.remove_edge(wrong)


def test_without_a_robust_kernel_a_wrong_closure_bends_the_map() -> None:
    gt = _circle()
    odom = _drifting_odometry(gt)
    n = len(gt)
    correct = [(0, n - 1, relative_pose(gt[n - 1], gt[0])), (1, n - 2, relative_pose(gt[n - 2], gt[1]))]
    wrong = (5, 25, _pose(3.0, -2.0, 0.8))
    plain = _graph(gt, odom, PoseGraphConfig(optimizer="lm", loop_kernel="none"), correct + [wrong])
    plain.optimize()
    assert _ate(plain, gt) > absolute_trajectory_error(odom, gt)
    # A redescending kernel under plain LM ignores even the correct closures after this much drift:
    # the reason 'gnc' is the default.
    gm = _graph(gt, odom, PoseGraphConfig(optimizer="lm", loop_kernel="geman_mcclure"), correct)
    gm.optimize()
    assert _ate(gm, gt) > 0.9 * absolute_trajectory_error(odom, gt)


def test_isam2_updates_incrementally() -> None:
    gt = _circle(20)
    g = PoseGraph(PoseGraphConfig(optimizer="isam2"))
    g.add_node(0, gt[0], fixed=True)
    g.optimize()
    for k in range(1, len(gt)):
        g.add_node(k, g.poses[k - 1] @ relative_pose(gt[k], gt[k - 1]))
        g.add_edge(k - 1, k, relative_pose(gt[k], gt[k - 1]))
        g.optimize()
    assert _ate(g, gt) < 1e-6


def test_open3d_export_round_trip(tmp_path) -> None:
    gt = _circle(12)
    odom = _drifting_odometry(gt, seed=1)
    info = EdgeNoise(rotation_deg=2.0, translation=0.3).information()
    g = PoseGraph()
    for k, T in enumerate(odom):
        g.add_node(k, T, fixed=k == 0)
        if k:
            g.add_edge(k - 1, k, relative_pose(T, odom[k - 1]))
    g.add_edge(0, 11, relative_pose(gt[11], gt[0]), kind="loop", information=info)
    g.optimize()
    path = g.write(tmp_path / "graph.json")
    back = o3d.io.read_pose_graph(str(path))
    assert len(back.nodes) == 12 and len(back.edges) == 12
    for k in range(12):
        np.testing.assert_allclose(back.nodes[k].pose, g.poses[k], atol=1e-9)
    loop = back.edges[-1]
    assert (loop.source_node_id, loop.target_node_id, loop.uncertain) == (11, 0, True)
    np.testing.assert_allclose(loop.information, info)
    # Open3D's convention: target_pose^-1 @ source_pose ~ edge transformation.
    for e in back.edges:
        pred = np.linalg.inv(back.nodes[e.target_node_id].pose) @ back.nodes[e.source_node_id].pose
        assert np.abs(pred[:3, 3] - np.asarray(e.transformation)[:3, 3]).max() < 0.5


def test_bad_input_is_rejected(tmp_path) -> None:
    g = PoseGraph()
    g.add_node(0, np.eye(4))
    with pytest.raises(ValueError, match="already exists"):
        g.add_node(0, np.eye(4))
    with pytest.raises(ValueError, match="does not exist"):
        g.add_edge(0, 1, np.eye(4))
    g.add_node(1, np.eye(4))
    with pytest.raises(ValueError, match="not a rotation"):
        g.add_edge(0, 1, np.diag([2.0, 1, 1, 1]))
    with pytest.raises(ValueError, match="positive definite"):
        g.add_edge(0, 1, np.eye(4), information=-np.eye(6))
    with pytest.raises(ValueError, match="no node is fixed"):
        g.optimize()
    with pytest.raises(ValueError, match=".json"):
        g.write(tmp_path / "graph.txt")
