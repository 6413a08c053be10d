"""Loop-closure candidates and verification with real registration on simulated rooms."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d.io import to_open3d
from bufferx_o3d.metrics import registration_error
from bufferx_o3d.pipelines.loop_closure import LoopClosureConfig, path_lengths, propose_candidates, verify_loop_closure
from bufferx_o3d.pipelines.scale import compute_registration_scale


def _line_then_back(n: int = 20, step: float = 1.0) -> list[np.ndarray]:
    """Drive n/2 steps along x, then back: late poses revisit early places."""
    xs = [step * k for k in range(n // 2)] + [step * (n // 2 - 1 - k) + 0.1 for k in range(n - n // 2)]
    poses = []
    for x in xs:
        T = np.eye(4)
        T[0, 3] = x
        poses.append(T)
    return poses


def test_candidates_are_nearby_earlier_scans_nearest_first() -> None:
    poses = _line_then_back()
    # Scan 19 is at x = 0.1: scans 0 (x = 0) and 1 (x = 1) are near, the recent ones are skipped.
    assert propose_candidates(poses, 19, radius=1.5, min_frame_gap=5, max_candidates=3) == [0, 1]
    assert propose_candidates(poses, 19, radius=1.5, min_frame_gap=5, max_candidates=1) == [0]
    # only the keyframes kept in memory may be candidates: the nearest keyframe, not the nearest scan
    assert propose_candidates(poses, 19, radius=1.5, min_frame_gap=5, max_candidates=1, among={1: None, 3: None}) == [1]
    assert propose_candidates(poses, 19, radius=1.5, min_frame_gap=5, max_candidates=3, among=range(2, 20)) == []
    assert propose_candidates(poses, 3, radius=10.0, min_frame_gap=5, max_candidates=3) == []
    assert propose_candidates(poses, 12, radius=0.5, min_frame_gap=5, max_candidates=3) == [7]  # x 7.1 vs 7
    assert propose_candidates(poses, 12, radius=0.5, min_frame_gap=6, max_candidates=3) == []
    # Scan 12 is 4.1 m of path after scan 7: a revisit only if that is far enough.
    assert propose_candidates(poses, 12, radius=0.5, min_frame_gap=1, max_candidates=3, min_travel=4.0) == [7]
    assert propose_candidates(poses, 12, radius=0.5, min_frame_gap=1, max_candidates=3, min_travel=4.5) == []
    np.testing.assert_allclose(path_lengths(poses)[[0, 9, 10, 11]], [0.0, 9.0, 9.1, 10.1])
    with pytest.raises(ValueError, match="query"):
        propose_candidates(poses, 20, radius=1.0, min_frame_gap=1, max_candidates=1)
    with pytest.raises(ValueError, match="radius"):
        propose_candidates(poses, 5, radius=0.0, min_frame_gap=1, max_candidates=1)


def test_the_search_radius_grows_with_the_path_between_candidate_and_query() -> None:
    """Odometry that drifted 2 m sideways over an 18 m out-and-back drive: scan 19 is estimated 2.0 m from scan 0
    and 2.1 m from scan 1, where it truly is 0.1 m and 0.9 m. A fixed 0.5 m radius finds neither, nor does it grown
    by 2 % of the path between them (18.2 m and 17.2 m: 0.86 m and 0.84 m, over 2x short); grown by 25 % (5.1 m and
    4.8 m, over 2x beyond) it finds both, nearest first, while the scans of the way back, 3 m of path or more behind
    and at least 3 m off (reach 1.3 m), stay out."""
    poses = _line_then_back()
    drifted = [T.copy() for T in poses]
    for k, T in enumerate(drifted):
        T[1, 3] += 2.0 * k / 19  # the drift grows along the path, 2 m by scan 19
    assert propose_candidates(drifted, 19, radius=0.5, min_frame_gap=3, max_candidates=3) == []
    assert propose_candidates(drifted, 19, 0.5, 3, 3, radius_per_metre=0.02) == []
    assert propose_candidates(drifted, 19, 0.5, 3, 1, radius_per_metre=0.25) == [0]
    assert propose_candidates(drifted, 19, 0.5, 3, 2, radius_per_metre=0.25) == [0, 1]
    # the path rule still holds: neither is a revisit if 40 m of path are asked for
    assert propose_candidates(drifted, 19, 0.5, 3, 2, min_travel=40.0, radius_per_metre=0.25) == []
    with pytest.raises(ValueError, match="radius_per_metre"):
        propose_candidates(drifted, 19, 0.5, 3, 3, radius_per_metre=-0.1)


@pytest.fixture(scope="module")
def room_setup(room_pair):
    source, target, T_gt = room_pair
    return source, target, T_gt, compute_registration_scale(source, target)


def _fixed_pose_registration(T: np.ndarray):
    """A global registration that always answers ``T`` (scored by Open3D), to exercise rejection."""

    def register(source: np.ndarray, target: np.ndarray) -> o3d.pipelines.registration.RegistrationResult:
        return o3d.pipelines.registration.evaluate_registration(to_open3d(source), to_open3d(target), 1.0, T)

    return register


def test_correct_closure_is_accepted_and_refined(room_setup) -> None:
    source, target, T_gt, scale = room_setup
    coarse = T_gt.copy()
    coarse[:3, 3] += [0.05, -0.04, 0.02]  # a coarse pose off by ~7 cm, as a global registration gives
    c = verify_loop_closure(
        3,
        17,
        target,
        source,
        scale,
        _fixed_pose_registration(coarse),
        LoopClosureConfig(),
        odometry_T_i_j=T_gt,
        distance_travelled=5.0,
    )
    assert c.accepted, c.reason
    assert (c.i, c.j) == (3, 17)
    err = registration_error(c.T_i_j, T_gt)
    assert err.rte < 0.03 and err.rre < 0.5
    assert c.fitness > 0.3 and c.num_correspondences > 100


def test_wrong_registration_is_rejected_by_fitness(room_setup) -> None:
    source, target, T_gt, scale = room_setup
    flip = np.eye(4)  # 30 degrees of yaw and 0.5 m off: partly overlapping, far outside ICP's reach
    c30, s30 = np.cos(np.radians(30)), np.sin(np.radians(30))
    flip[:3, :3] = [[c30, -s30, 0], [s30, c30, 0], [0, 0, 1]]
    flip[:3, 3] = [0.4, -0.3, 0.0]
    c = verify_loop_closure(0, 1, target, source, scale, _fixed_pose_registration(flip @ T_gt))
    assert not c.accepted
    assert "fitness" in c.reason


def test_failed_global_registration_is_rejected(room_setup) -> None:
    source, target, _, scale = room_setup
    c = verify_loop_closure(0, 1, target, source, scale, lambda s, t: o3d.pipelines.registration.RegistrationResult())
    assert not c.accepted and c.reason == "global registration found no pose"


def test_closure_further_from_odometry_than_any_drift_is_rejected(room_setup) -> None:
    source, target, T_gt, scale = room_setup
    far = T_gt.copy()
    far[:3, 3] += [20.0, 0.0, 0.0]  # odometry says the scans are 20 m from where registration puts them
    cfg = LoopClosureConfig()
    c = verify_loop_closure(
        0, 1, target, source, scale, _fixed_pose_registration(T_gt), cfg, odometry_T_i_j=far, distance_travelled=10.0
    )
    # 10 m of path allow 5 m + 30 %: 8 m, far less than 20 m
    assert not c.accepted and "further from odometry than any drift" in c.reason, c.reason
    # Enough travel between the scans (5 m + 30 % of 150 m = 50 m) and the same offset is within the sanity bound:
    # the consistency of the closures with each other decides then (closure_consistency).
    ok = verify_loop_closure(
        0, 1, target, source, scale, _fixed_pose_registration(T_gt), cfg, odometry_T_i_j=far, distance_travelled=150.0
    )
    assert ok.accepted, ok.reason


def test_the_drift_bound_has_one_name_and_old_settings_files_still_load() -> None:
    old = LoopClosureConfig.model_validate({"consistency_translation": 2.0, "drift_per_metre": 0.1, "min_fitness": 0.4})
    assert (old.drift_bound_translation, old.drift_bound_per_metre, old.min_fitness) == (2.0, 0.1, 0.4)
    assert not any(name.startswith("consistency_") for name in LoopClosureConfig.model_fields)
    with pytest.raises(ValueError, match="extra"):
        LoopClosureConfig.model_validate({"drift_bound_speed": 1.0})
