"""Which closures LoopClosingSLAM verifies and believes: searches spaced by path, no drift bound across a step the
odometry's own check flagged, consistent sets ranked by distinct places."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gtsam")

from bufferx_o3d.pipelines.closure_consistency import (  # noqa: E402
    ClosureConsistencyConfig,
    ConsistencyMatrix,
    select_consistent,
)
from bufferx_o3d.pipelines.global_registration import make_global_registration  # noqa: E402
from bufferx_o3d.pipelines.loop_closure import LoopClosure, LoopClosureConfig, path_lengths  # noqa: E402
from bufferx_o3d.pipelines.pose_graph import PoseGraph  # noqa: E402
from bufferx_o3d.pipelines.simulation import simulate_handheld  # noqa: E402
from bufferx_o3d.pipelines.slam import LoopClosingSLAM, SLAMConfig  # noqa: E402
from bufferx_o3d.transforms import inverse, make_transform, relative_pose, rotation_error  # noqa: E402


def _yaw(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def walk():
    """A handheld VLP-16 walk out and back (24 scans, 0.6 m apart): the last scans revisit the first."""
    return simulate_handheld("vlp16", frames=24, seed=0)


class Replayed:
    """Odometry that gives back poses it was handed (the truth, or a truth with a failure in it) and the steps its
    check would have flagged."""

    def __init__(self, poses: list[np.ndarray], suspects: tuple[int, ...] = ()) -> None:
        self.poses, self.suspects, self.k = poses, list(suspects), 0

    def register(self, scan: np.ndarray) -> np.ndarray:
        self.k += 1
        return self.poses[self.k - 1]


class Counted:
    """A real global registration that counts its calls."""

    def __init__(self, register) -> None:
        self.register, self.calls = register, 0

    def __call__(self, source, target):
        self.calls += 1
        return self.register(source, target)


def _config(**update) -> SLAMConfig:
    loop = LoopClosureConfig(min_frame_gap=4, min_travel_factor=0.5, min_correspondences=50)
    return SLAMConfig(loop_closure=loop, **update)


def _truth(walk) -> list[np.ndarray]:
    return [inverse(walk.poses[0]) @ T for T in walk.poses]


def _run(walk, odometry, config, register) -> LoopClosingSLAM:
    slam = LoopClosingSLAM(register, config, odometry=odometry)
    for scan in walk.scans:
        slam.add_scan(scan)
    return slam


@pytest.fixture(scope="module")
def fast():
    return make_global_registration("bufferx", "fast")


def test_closure_searches_are_spaced_by_the_path_walked(walk, fast) -> None:
    every = Counted(fast)
    _run(walk, Replayed(_truth(walk)), _config(query_spacing=0), every)
    spaced = Counted(fast)
    slam = _run(walk, Replayed(_truth(walk)), _config(), spaced)  # default: half the median range (~3 m)
    assert every.calls >= 6
    assert spaced.calls * 2 <= every.calls
    assert any(c.accepted for c in slam.closures)  # the revisit is still closed


def test_no_drift_bound_judges_a_closure_across_a_flagged_step(walk, fast) -> None:
    truth = _truth(walk)
    # odometry that failed at scan 6: every later pose 40 deg and 3 m off, as a missed fast turn leaves it
    failure = make_transform(_yaw(40.0), [3.0, -2.0, 0.0])
    failed = truth[:6] + [truth[5] @ failure @ relative_pose(T, truth[5]) for T in truth[6:]]
    config = _config(query_spacing=0, query_every=3)
    config.loop_closure.drift_bound_translation = 1.0  # a tight sanity bound, so that the failure exceeds it
    trusted = _run(walk, Replayed(failed), config, fast)
    flagged = _run(walk, Replayed(failed, suspects=(6,)), config, fast)
    bound = [c for c in trusted.closures if c.reason.startswith("further from odometry")]
    assert bound, [c.reason for c in trusted.closures]
    assert not [c for c in flagged.closures if c.reason.startswith("further from odometry")]
    assert any(c.accepted for c in flagged.closures)


def _closure(i: int, j: int, T: np.ndarray, fitness: float = 0.6) -> LoopClosure:
    return LoopClosure(i, j, T, fitness, 0.05, 900, True, "verified")


def test_a_consistent_set_from_one_place_loses_to_one_from_two_places() -> None:
    """Three closures of one keyframe (a look-alike that matched neighbouring scans) agree with each other; two
    closures at two places agree too, on another correction: the two places win, and alone the one-place set
    would be held to the single-closure rule."""
    poses = [make_transform(np.eye(3), [float(k), 0.0, 0.0]) for k in range(40)]
    lengths = path_lengths(poses)
    right = [_closure(2, 30, relative_pose(poses[30], poses[2])), _closure(8, 36, relative_pose(poses[36], poses[8]))]
    wrong_T = make_transform(_yaw(90.0), [0.0, 5.0, 0.0])
    look_alike = [_closure(15, j, wrong_T @ relative_pose(poses[j], poses[15]), 0.7) for j in (25, 26, 27)]
    decided = select_consistent(right + look_alike, poses, lengths, ClosureConsistencyConfig())
    assert [c.accepted for c in decided] == [True, True, False, False, False]
    alone = select_consistent(look_alike, poses, lengths, ClosureConsistencyConfig(single_min_fitness=0.8))
    assert not any(c.accepted for c in alone)  # one place is one closure: not confident enough alone


def test_closures_do_not_vouch_for_each_other_through_odometry_the_check_could_not_repair() -> None:
    """A right closure and a wrong one that agree through odometry which failed between the wrong one's scans
    (turned 90 deg there without noticing, as a narrow field of view's odometry can): through a step the odometry's
    check flagged and could not repair, agreement proves nothing, and each closure stands alone."""
    truth = [make_transform(np.eye(3), [float(k), 0.0, 0.0]) for k in range(90)]
    failure = make_transform(_yaw(90.0), [0.0, 0.0, 0.0])
    odometry = truth[:70] + [truth[69] @ failure @ relative_pose(T, truth[69]) for T in truth[70:]]
    lengths = path_lengths(odometry)
    right = _closure(13, 31, relative_pose(truth[31], truth[13]), fitness=0.58)
    # scan 80 taken for scan 62 turned by the odometry's own failure: 90 deg off the truth, yet odometry agrees
    wrong = _closure(62, 80, relative_pose(odometry[80], odometry[62]), fitness=0.53)
    assert rotation_error(wrong.T_i_j, relative_pose(truth[80], truth[62])) > 80
    through = select_consistent([right, wrong], odometry, lengths, ClosureConsistencyConfig())
    assert [c.accepted for c in through] == [True, True], [c.reason for c in through]
    untrusted = select_consistent([right, wrong], odometry, lengths, ClosureConsistencyConfig(), untrusted=[70])
    assert [c.accepted for c in untrusted] == [True, False]  # the more confident one alone
    assert "alone" in untrusted[1].reason
    # a flagged step outside both closures' cycle changes nothing
    outside = select_consistent([right, wrong], odometry, lengths, ClosureConsistencyConfig(), untrusted=[85])
    assert [c.accepted for c in outside] == [True, True]


def _beyond_a_failure():
    """A straight walk whose odometry turned 20 deg and slid 1 m at step 70 without noticing, and four right
    closures: two that reach back from before the failure (scans 50 and 54), two from beyond it (80 and 84)."""
    truth = [make_transform(np.eye(3), [float(k), 0.0, 0.0]) for k in range(90)]
    failure = make_transform(_yaw(20.0), [0.0, 1.0, 0.0])
    odometry = truth[:70] + [truth[69] @ failure @ relative_pose(T, truth[69]) for T in truth[70:]]
    closures = [_closure(i, j, relative_pose(truth[j], truth[i])) for i, j in ((10, 50), (14, 54), (20, 80), (24, 84))]
    return truth, odometry, closures


def test_closures_beyond_an_odometry_failure_are_accepted_as_a_set_of_their_own() -> None:
    """Through a step the odometry's check flagged and could not repair, the closures before it and those beyond
    it can neither vouch for nor contradict each other: each pair, consistent within itself, is accepted. Taken
    for trusted, the failure makes the pairs contradict each other and one pair is thrown away."""
    truth, odometry, closures = _beyond_a_failure()
    lengths = path_lengths(odometry)
    flagged = select_consistent(closures, odometry, lengths, ClosureConsistencyConfig(), untrusted=[70])
    assert [c.accepted for c in flagged] == [True] * 4, [c.reason for c in flagged]
    trusted = select_consistent(closures, odometry, lengths, ClosureConsistencyConfig())
    assert sum(c.accepted for c in trusted) == 2, [c.reason for c in trusted]
    # incremental, as LoopClosingSLAM decides: the same
    matrix = ConsistencyMatrix()
    matrix.add(closures, odometry, lengths, untrusted=[70])
    again = select_consistent(closures, odometry, lengths, ClosureConsistencyConfig(), [70], matrix=matrix)
    assert [c.accepted for c in again] == [True] * 4
    # a set beyond the failure that contradicts the accepted ones through trusted odometry is still rejected
    wrong = [_closure(30, j, make_transform(_yaw(90.0), [0.0, 4.0, 0.0]) @ relative_pose(truth[j], truth[30]))
             for j in (56, 60)]  # fmt: skip
    mixed = select_consistent(closures + wrong, odometry, lengths, ClosureConsistencyConfig(), untrusted=[70])
    assert [c.accepted for c in mixed] == [True] * 4 + [False] * 2, [c.reason for c in mixed]


def test_the_pose_graph_lets_closures_beyond_a_flagged_step_place_what_follows() -> None:
    """The four closures of the failed walk in the pose graph: with the flagged step held loosely the walk beyond
    it returns onto the truth; held as tightly as any step, the closures and the failed step share the error."""
    truth, odometry, closures = _beyond_a_failure()
    error = {}
    for name, untrusted in (("loose", [70]), ("tight", [])):
        graph = PoseGraph.from_odometry(odometry, closures, untrusted=untrusted)
        estimate = graph.optimize()
        error[name] = max(float(np.linalg.norm(estimate[k][:3, 3] - truth[k][:3, 3])) for k in range(90))
    # measured: 0.016 m loose, 1.45 m tight (each about 3x inside its bar)
    assert error["loose"] < 0.05 and error["tight"] > 0.5, error


def test_slam_holds_the_steps_its_odometry_could_not_repair_loosely(walk) -> None:
    import open3d as o3d

    class Unrepaired(Replayed):
        unrepaired = [6]

    def no_pose(source, target):
        return o3d.pipelines.registration.RegistrationResult()

    slam = _run(walk, Unrepaired(_truth(walk), suspects=(6,)), _config(), no_pose)
    loose = slam.config.pose_graph.untrusted_odometry_noise.information()
    tight = slam.config.pose_graph.odometry_noise.information()
    steps = {e.j: e.information for e in slam.graph.edges if e.kind == "odometry"}
    assert np.allclose(steps[6], loose) and all(np.allclose(steps[k], tight) for k in steps if k != 6)


def test_the_consistency_matrix_tests_each_pair_once_and_agrees_with_testing_all() -> None:
    """Closures verified one after another along a drifting trajectory (right ones and 90-deg look-alikes, flagged
    odometry steps arriving as the walk goes on): after each new closure the incremental matrix is the full test of
    every pair, and over the whole run each pair was tested once (n(n-1)/2 cycle tests, not ~n^3/6)."""
    import bufferx_o3d.pipelines.closure_consistency as cc

    rng = np.random.default_rng(7)
    truth = [make_transform(_yaw(3.0 * k), [float(k), 0.1 * k, 0.0]) for k in range(200)]
    drift = make_transform(_yaw(0.05), [0.01, 0.0, 0.0])
    odometry = [truth[0]]
    for k in range(1, 200):
        odometry.append(odometry[-1] @ drift @ relative_pose(truth[k], truth[k - 1]))
    lengths = path_lengths(odometry)
    config = ClosureConsistencyConfig()
    matrix = cc.ConsistencyMatrix(config)
    calls = {"n": 0}
    original = cc.disagreement

    def counted(*args):
        calls["n"] += 1
        return original(*args)

    closures: list[LoopClosure] = []
    steps: list[int] = []
    try:
        cc.disagreement = counted
        for j in range(40, 200, 4):
            i = int(rng.integers(0, j - 30))
            T = relative_pose(truth[j], truth[i])
            if rng.random() < 0.3:
                T = make_transform(_yaw(90.0), [0.0, 4.0, 0.0]) @ T
            new = [_closure(i, j, T, fitness=float(rng.uniform(0.4, 0.8)))]
            if rng.random() < 0.2:
                steps.append(j)  # flagged at scan j, before its closures are verified
            before = calls["n"]
            matrix.add(new, odometry, lengths, steps)
            assert calls["n"] - before == len(closures)  # the new closure against each earlier one, no more
            closures += new
            full = cc.consistency_matrix(
                [cc.correction(c.T_i_j, odometry[c.i], odometry[c.j]) for c in closures],
                [odometry[c.j][:3, 3] for c in closures],
                cc.path_between([lengths[c.i] for c in closures], [lengths[c.j] for c in closures]),
                config,
            ) & ~cc.crosses(closures, steps)
            assert np.array_equal(matrix.consistent, full)
    finally:
        cc.disagreement = original
    n = len(closures)
    assert n == 40 and 0 < matrix.consistent.sum() < n * n
    decided = select_consistent(closures, odometry, lengths, config, steps, matrix=matrix)
    assert [c.accepted for c in decided] == [
        c.accepted for c in select_consistent(closures, odometry, lengths, config, steps)
    ]
    # a step flagged inside earlier cycles (not how the odometry flags them) makes every pair be tested again
    matrix.add([], odometry, lengths, steps + [45])
    assert np.array_equal(
        matrix.consistent[:n, :n],
        cc.consistency_matrix(
            [cc.correction(c.T_i_j, odometry[c.i], odometry[c.j]) for c in closures],
            [odometry[c.j][:3, 3] for c in closures],
            cc.path_between([lengths[c.i] for c in closures], [lengths[c.j] for c in closures]),
            config,
        )
        & ~cc.crosses(closures, steps + [45]),
    )
    with pytest.raises(ValueError, match="other closures"):
        select_consistent(closures[:-1], odometry, lengths, config, steps, matrix=matrix)


def test_closure_searches_thin_out_where_every_registration_fails() -> None:
    """A walk out and back whose every closure registration finds no pose (a lost odometry, or a narrow view that
    never sees the same walls twice): after each failed search the next waits twice the spacing, up to
    max_query_backoff times; with the backoff off, a registration every spacing of the way back."""
    import open3d as o3d

    from bufferx_o3d.pipelines.loop_closure import median_range

    class OutAndBack:
        """Odometry of a sensor walking 1 m a scan along x for 200 scans, then back."""

        def __init__(self) -> None:
            self.k = 0

        def register(self, scan):
            x = self.k if self.k < 200 else 400 - self.k
            self.k += 1
            return make_transform(t=[float(x), 0, 0])

    rng = np.random.default_rng(5)
    scans = [rng.uniform(-6, 6, size=(1500, 3)) for _ in range(400)]
    spacing = median_range(scans[0]) / 2  # the default: half the search radius, ~3 m

    def run(backoff: int) -> list[float]:
        slam = LoopClosingSLAM(None, SLAMConfig(max_query_backoff=backoff), odometry=OutAndBack())
        at: list[float] = []

        def fails(source, target):
            at.append(slam._travelled)
            return o3d.pipelines.registration.RegistrationResult()  # identity, fitness 0: no pose

        slam._register = fails
        for s in scans:
            slam.add_scan(s)
        assert not any(c.accepted for c in slam.closures)
        return at

    every, thinned = run(1), run(8)
    assert np.all(np.diff(every) < spacing + 1.1)  # a search every spacing (to the next whole metre walked)
    gaps = np.diff(thinned)
    assert len(every) > 2.5 * len(thinned) and len(thinned) >= 5  # measured 63 against 10
    # twice the wait after each failed search, then 8x; to within the 1 m a scan walks and the few % by which the
    # query scans' median ranges differ
    expected = spacing * np.array([2, 4, 8, 8])
    assert np.all(np.abs(gaps[:4] - expected) <= 1.0 + 0.1 * expected), gaps / spacing  # measured <= 1.3 m


def test_a_revisit_the_odometry_drifted_away_from_is_searched_within_the_grown_radius(walk, fast) -> None:
    """Odometry drifting 15 % of the path puts the walk's last scan 0.7 m from its first, where it truly is 2 cm: a
    fixed 0.3 m radius proposes nothing, the radius grown by 15 % of the 10 m walked between them (1.8 m) proposes
    the first scans, and the closure, registered without any guess, is accepted and right (3 mm / 0.09 deg off on
    the machine it was written on)."""
    from bufferx_o3d.pipelines.simulation import drifted_odometry

    truth = _truth(walk)
    odometry = drifted_odometry(truth, 0.15)
    assert 0.6 < np.linalg.norm(odometry[-1][:3, 3] - odometry[0][:3, 3]) < 0.8
    runs = {}
    for grow in (0.0, 0.15):
        config = _config(query_spacing=0, query_every=len(walk.scans) - 1)
        config.loop_closure.search_radius = 0.3
        config.loop_closure.search_radius_per_metre = grow
        runs[grow] = _run(walk, Replayed(odometry), config, fast)
    assert runs[0.0].closures == []
    accepted = [c for c in runs[0.15].closures if c.accepted]
    assert accepted, [c.reason for c in runs[0.15].closures]
    for c in accepted:
        T_true = relative_pose(truth[c.j], truth[c.i])
        assert np.linalg.norm(c.T_i_j[:3, 3] - T_true[:3, 3]) < 0.1
        assert rotation_error(c.T_i_j, T_true) < 1.0
