"""Loop-closure acceptance that holds whatever the odometry drift (pipelines/closure_consistency.py).

One simulated lap (kitti-like, scene seed 0, a VLP-16: one lap is 179 scans, 177 m; the drive goes on to scan 199,
past the start again). Three true revisits, scans 179, 185 and 191 onto scans 0, 6 and 12, are registered once for
the module (BUFFER-X 'fast', or FPFH + RANSAC without the bundled weights). Drift only changes the odometry, so
each drift level reuses them: ground truth turned into odometry that drifts 0.5, 2, 5 and 10 % of the path, in
translation and yaw (:func:`~bufferx_o3d.pipelines.simulation.drifted_odometry`; the position error where the lap
closes is 1.06-1.09 x that share of the lap). Injected wrong closures claim the confidence of the best true one:
three with random poses between random scans, three look-alike places (two scans 25 m or more apart claimed to be
one place, with the pose of a true revisit, as a registration of two similar street corners returns).

Margins, measured at every drift (AMD EPYC, one thread, BUFFER-X 'fast' at fp32; worst case over the drifts):
the cycle error of two true closures is at most 0.085 of its tolerance (asserted: below 0.5, 5.9x); every wrong
closure fails the cycle test with some true closure by at least 3.6x its tolerance (asserted: above 1.5, 2.4x);
with the closures the ATE is at most 0.147 of the odometry's (0.282 -> 0.036 m at 0.5 %, 5.53 -> 0.82 m at 10 %;
asserted: below 0.4, 2.7x), and the same with the one confident closure alone (at most 0.144); the true closures
use at most 0.32 of the sanity bound at 10 % drift (asserted: below 0.65, 2x).
"""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d.metrics import absolute_trajectory_error
from bufferx_o3d.pipelines.closure_consistency import (
    ClosureConsistencyConfig,
    correction,
    disagreement,
    path_between,
    select_consistent,
    tolerance,
)
from bufferx_o3d.pipelines.global_registration import global_registration_for_example
from bufferx_o3d.pipelines.loop_closure import (
    LoopClosure,
    closure_summary,
    find_loop_closures,
    path_lengths,
    verify_loop_closure,
)
from bufferx_o3d.pipelines.pose_graph import PoseGraph
from bufferx_o3d.pipelines.scale import compute_registration_scale
from bufferx_o3d.pipelines.simulation import drifted_odometry, injected_wrong_closures, simulate_drives
from bufferx_o3d.transforms import relative_pose
from bufferx_o3d.weights import bundled_weights_available

DRIFTS = (0.005, 0.02, 0.05, 0.10)
REVISITS = (0, 6, 12)  # scan k of the first pass, seen again one lap later
METHOD = "bufferx" if bundled_weights_available() else "fpfh"


@pytest.fixture(scope="module")
def lap():
    drive = simulate_drives("kitti-like", [("vlp16", 0, 0, 200)], seed=0)[0]
    assert drive.lap == 179
    register = global_registration_for_example(METHOD, True, None)
    scale = compute_registration_scale(drive.scans[1], drive.scans[0])
    true = [
        verify_loop_closure(k, drive.lap + k, drive.scans[k], drive.scans[drive.lap + k], scale, register)
        for k in REVISITS
    ]
    assert all(c.accepted for c in true), [c.reason for c in true]
    return drive, true, scale, register


def _wrong_closures(drive, true) -> list[LoopClosure]:
    """Random poses between random scans, and look-alike places, each as confident as the best true closure."""
    wrong = injected_wrong_closures(drive.poses, max(true, key=lambda c: c.fitness))
    assert len(wrong) == 6
    return wrong


def _optimized(odometry: list[np.ndarray], closures: list[LoopClosure]) -> tuple[list[np.ndarray], PoseGraph]:
    graph = PoseGraph.from_odometry(odometry, closures)
    estimate = graph.optimize()
    return [estimate[k] for k in range(len(odometry))], graph


def _ratio(odometry, closures, cfg, lengths, a: LoopClosure, b: LoopClosure) -> float:
    """Cycle error of closures a and b over its tolerance (the larger of translation and rotation)."""
    t, r = disagreement(
        correction(a.T_i_j, odometry[a.i], odometry[a.j]),
        correction(b.T_i_j, odometry[b.i], odometry[b.j]),
        odometry[a.j][:3, 3],
        odometry[b.j][:3, 3],
    )
    path = path_between([lengths[a.i], lengths[b.i]], [lengths[a.j], lengths[b.j]])[0, 1]
    t_tol, r_tol = tolerance(path, cfg)
    return max(t / t_tol, r / r_tol)


@pytest.mark.parametrize("drift", DRIFTS)
def test_true_closures_are_kept_and_wrong_ones_get_no_weight_at_any_drift(lap, drift) -> None:
    drive, true, _, _ = lap
    odometry = drifted_odometry(drive.poses, drift)
    lengths = path_lengths(odometry)
    cfg = ClosureConsistencyConfig()
    wrong = _wrong_closures(drive, true)
    decided = select_consistent(true + wrong, odometry, lengths, cfg)
    assert [c.accepted for c in decided] == [True] * len(true) + [False] * len(wrong), [c.reason for c in decided]
    assert all("PCM" in c.reason for c in decided[len(true) :])
    # margins of the rule itself: true pairs well inside the tolerance, every wrong one far outside it for some true
    assert max(_ratio(odometry, true, cfg, lengths, a, b) for a in true for b in true if a is not b) < 0.5
    for w in wrong:
        assert max(_ratio(odometry, true, cfg, lengths, w, c) for c in true) > 1.5, (w.i, w.j)
    # the loop closes: ATE falls, and the wrong closures are not in the graph at all (weight 0)
    poses, graph = _optimized(odometry, decided)
    before = absolute_trajectory_error(odometry, drive.poses)
    after = absolute_trajectory_error(poses, drive.poses)
    assert after < 0.4 * before, (before, after)
    assert {(e.i, e.j) for e in graph.edges if e.kind == "loop"} == {(c.i, c.j) for c in true}


@pytest.mark.parametrize("drift", DRIFTS)
def test_one_confident_revisit_closes_the_loop_alone(lap, drift) -> None:
    drive, true, _, _ = lap
    odometry = drifted_odometry(drive.poses, drift)
    lengths = path_lengths(odometry)
    alone = true[0]  # scan 179 onto scan 0, fitness 0.79: the only closure of a one-revisit loop
    weak = [  # random poses that only just passed verification (the 0.30-0.39 of wrong registrations measured)
        LoopClosure(c.i, c.j, c.T_i_j, 0.35, c.inlier_rmse, 150, True, "") for c in _wrong_closures(drive, true)[:3]
    ]
    decided = select_consistent([alone] + weak, odometry, lengths)
    assert [c.accepted for c in decided] == [True, False, False, False], [c.reason for c in decided]
    poses, _ = _optimized(odometry, decided)
    before = absolute_trajectory_error(odometry, drive.poses)
    after = absolute_trajectory_error(poses, drive.poses)
    assert after < 0.4 * before, (before, after)


def test_the_sanity_bound_is_far_from_the_tested_drift(lap) -> None:
    """The per-closure odometry bound (5 m + 30 % of the path between the two scans) is a sanity check only: at
    10 % drift the true closures are well inside it, so it never decides between right and wrong closures."""
    from bufferx_o3d.pipelines.loop_closure import LoopClosureConfig
    from bufferx_o3d.transforms import translation_error

    drive, true, _, _ = lap
    odometry = drifted_odometry(drive.poses, max(DRIFTS))
    lengths = path_lengths(odometry)
    cfg = LoopClosureConfig()
    for c in true:
        bound = cfg.drift_bound_translation + cfg.drift_bound_per_metre * (lengths[c.j] - lengths[c.i])
        off = translation_error(c.T_i_j, relative_pose(odometry[c.j], odometry[c.i]))
        assert off < 0.65 * bound, (c.i, c.j, off, bound)


def test_no_revisit_and_a_single_scan_give_no_closure_and_say_so(lap) -> None:
    drive, _, scale, register = lap
    calls = []

    def counting(source, target):
        calls.append(1)
        return register(source, target)

    first_half = find_loop_closures(drive.scans[:90], drive.poses[:90], scale, counting)
    assert first_half == [] and calls == []  # half a lap: no scan returns, nothing to register
    assert "no revisit" in closure_summary(first_half, 90)
    single = find_loop_closures(drive.scans[:1], drive.poses[:1], scale, counting)
    assert single == [] and calls == []
    assert closure_summary(single, 1).startswith("1 scan: no loop closure")


def test_a_candidate_that_registers_to_the_identity_is_rejected_with_its_reason(lap) -> None:
    import open3d as o3d

    from bufferx_o3d.io import to_open3d

    drive, true, scale, _ = lap

    def identity(source, target):  # answers 'no motion' for scans 20 m apart
        return o3d.pipelines.registration.evaluate_registration(to_open3d(source), to_open3d(target), 1.0, np.eye(4))

    i, j = 0, 20
    c = verify_loop_closure(i, j, drive.scans[i], drive.scans[j], scale, identity)
    assert not c.accepted and c.reason.startswith("fitness"), c.reason
    failed = verify_loop_closure(
        i, j, drive.scans[i], drive.scans[j], scale, lambda s, t: o3d.pipelines.registration.RegistrationResult()
    )
    assert not failed.accepted and failed.reason == "global registration found no pose"
    decided = select_consistent([c, failed], drive.poses, path_lengths(drive.poses))
    assert not any(d.accepted for d in decided)
    assert "no loop closed (fitness" in closure_summary(decided, len(drive.scans))


def test_slam_drops_a_lone_closure_once_consistent_closures_contradict_it(lap) -> None:
    """LoopClosingSLAM decides again with every verified closure: a look-alike that came first, more confident
    than any true one, closes the loop alone until two true closures agree; then it leaves the graph."""
    from bufferx_o3d.pipelines.slam import LoopClosingSLAM

    drive, true, _, register = lap
    odometry = drifted_odometry(drive.poses, 0.05)
    slam = LoopClosingSLAM(register)
    slam.keyframes = dict(enumerate(drive.scans))  # the graph as add_scan builds it, on the drifted odometry
    slam.odometry_poses = list(odometry)
    slam.graph = PoseGraph.from_odometry(odometry, config=slam.config.pose_graph)
    look_alike = _wrong_closures(drive, true)[3]
    look_alike = LoopClosure(look_alike.i, look_alike.j, look_alike.T_i_j, 0.99, 0.1, 9000, True, "accepted")

    def loops() -> set:
        return {(e.i, e.j) for e in slam.graph.edges if e.kind == "loop"}

    for c in (look_alike, true[0]):
        slam.closures.append(c)
        slam._decide([c])
        assert loops() == {(look_alike.i, look_alike.j)}
    slam.closures.append(true[1])
    assert slam._decide([true[1]])
    assert loops() == {(true[0].i, true[0].j), (true[1].i, true[1].j)}
    assert [c.accepted for c in slam.closures] == [False, True, True]
    assert "PCM" in slam.closures[0].reason
    slam.graph.optimize()
    assert absolute_trajectory_error(slam.poses, drive.poses) < 0.4 * absolute_trajectory_error(odometry, drive.poses)
