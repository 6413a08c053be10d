"""No silent wrong pose: pairs built to fool a registration are refused as ambiguous (bundled weights, preset
'fast' unless said), the runner-up stays on the result, and every consumer sees the refusal as one.

Each refusal test fails with its check removed: the support margin's (``ambiguity.min_margin = 0``; the winner then
passes as a success, as ``test_without_the_check_the_same_winner_is_a_success`` shows for the turned room) or the
repetition check's (``ambiguity.min_repetition_margin = 0``: the corridor with 'fast' and the street, whose support
margins pass)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.api import to_registration_result
from bufferx_o3d.benchmark.fooling import fooling_pair, uniform_cubes
from bufferx_o3d.datasets.registry import get_suite
from bufferx_o3d.metrics import score_registration
from bufferx_o3d.pipelines.global_registration import make_global_registration

TEST_SEED = 777001  # outside the seed plan's splits, as the other fixtures


@pytest.fixture(scope="module")
def fast():
    return BufferX(BufferXConfig.preset("fast"), device="cpu")


def _refused_as_ambiguous(result, by: str = "support") -> None:
    """``by`` 'support': the runner-up's support is too close; 'repetition': a far translation of the winner fits
    the structure nearly as well (the support margin may be decisive)."""
    amb = BufferXConfig().ambiguity
    assert not result.success and result.cause == "ambiguous", (result.cause, result.message)
    assert np.array_equal(result.transformation, np.eye(4)) and result.fitness == 0.0
    assert result.rivalry is not None and not result.rivalry.decisive
    if by == "support":
        assert result.margin < amb.min_margin
        assert result.runner_up is not None and result.runner_up.num_inliers > 0
        assert "ambiguous" in result.message and "runner-up" in result.message
    else:
        rep = result.rivalry.repetition
        assert rep is not None and rep.shift is not None and rep.margin < amb.min_repetition_margin
        assert "repetition margin" in result.message


@pytest.mark.parametrize("name", ["turned-room-90", "turned-room-180"])
def test_a_scene_that_repeats_itself_is_refused_as_ambiguous(name, fast):
    pair = fooling_pair(name, TEST_SEED)
    _refused_as_ambiguous(fast.register(pair.source, pair.target))


def test_a_part_the_same_after_a_half_turn_about_its_own_axis_is_refused_by_the_turned_winner():
    """A flat part scanned all around, moved and tilted between the scans, the same after a half turn about its
    normal: the winner flipped about that axis fits as well. The turns about the target's vertical alone do not
    see it (the part lies tilted), and the winner passes; with the half turns about the overlap's principal axes
    the repetition check refuses it. Draw 777006 is a silent wrong pose without them (a half turn off)."""
    accurate = BufferXConfig.preset("accurate")
    vertical = accurate.with_overrides([("ambiguity", "repetition_turn_axes", "vertical")])
    assert accurate.ambiguity.repetition_turn_axes == "principal"
    bar = accurate.ambiguity.min_repetition_margin
    for seed in (777002, 777006):
        pair = fooling_pair("flipped-part", seed)
        turned = BufferX(accurate, device="cpu").register(pair.source, pair.target)
        _refused_as_ambiguous(turned, by="repetition")
        assert turned.rivalry.repetition.turn_deg == 180.0 and turned.rivalry.repetition.turn_axis is not None
        upright = BufferX(vertical, device="cpu").register(pair.source, pair.target)
        assert upright.success and upright.rivalry.repetition.margin > bar  # measured 2.39, 2.00
        assert turned.rivalry.repetition.margin < bar  # measured 0.98, 1.31
        if seed == 777006:
            assert not score_registration(upright.transformation, pair.T_gt, pair.criteria).success


def test_a_corridor_of_identical_doors_is_refused_as_ambiguous():
    pair = fooling_pair("door-corridor", TEST_SEED)
    _refused_as_ambiguous(BufferX(BufferXConfig.preset("accurate"), device="cpu").register(pair.source, pair.target))


def test_the_fast_preset_refuses_a_corridor_of_identical_doors():
    """The descriptors cannot tell the doors apart: over six random draws (the config's seed) 'fast' ends every time
    on a pose one door pair off, refused each time. Where its support margin over the runner-up is decisive (seed 5:
    1.82 at 400 keypoints; with Open3D's voxel order, whose draws differed, seed 0: 1.77), a placement shifted by
    one door (3 m) lays the door frames onto door frames again and the repetition check refuses it; without the
    check that draw is a silent wrong pose."""
    pair = fooling_pair("door-corridor", TEST_SEED)
    amb = BufferXConfig().ambiguity
    passed_support = []
    for seed in range(6):
        cfg = BufferXConfig.preset("fast").model_copy(update={"seed": seed})
        result = BufferX(cfg, device="cpu").register(pair.source, pair.target)
        assert not result.success and result.cause == "ambiguous", (seed, result.message)
        assert not score_registration(result.rivalry.winner.transformation, pair.T_gt, pair.criteria).success
        if result.margin >= amb.min_margin:  # the support check alone would pass it
            _refused_as_ambiguous(result, by="repetition")
            passed_support.append(seed)
    assert passed_support, "no draw had a decisive support margin: the repetition check was not tested"
    seed = passed_support[0]
    unchecked = BufferX(
        BufferXConfig.preset("fast")
        .model_copy(update={"seed": seed})
        .with_overrides([("ambiguity", "min_repetition_margin", 0.0)]),
        device="cpu",
    ).register(pair.source, pair.target)
    assert unchecked.success  # without the check: a silent wrong pose
    assert not score_registration(unchecked.transformation, pair.T_gt, pair.criteria).success


def test_a_street_of_identical_buildings_is_refused_as_ambiguous(fast):
    """Scans one building (15 m) apart look alike: the 'same place' pose wins by a support margin of 3, and the true
    shift is not even its runner-up. The whole placement shifted by one building fits the facades' edges nearly as
    well as the winner, and the repetition check refuses it."""
    pair = fooling_pair("building-street", TEST_SEED)
    result = fast.register(pair.source, pair.target)
    _refused_as_ambiguous(result, by="repetition")
    assert result.margin >= BufferXConfig().ambiguity.min_margin
    # the street is its own half turn too (its best rival now); by translations alone, one building
    shifts = BufferXConfig.preset("fast").with_overrides([("ambiguity", "repetition_turns", False)])
    by_shifts = BufferX(shifts, device="cpu").register(pair.source, pair.target)
    _refused_as_ambiguous(by_shifts, by="repetition")
    assert by_shifts.rivalry.repetition.turn_deg == 0.0
    assert np.linalg.norm(by_shifts.rivalry.repetition.shift) == pytest.approx(15.0, abs=1.0)  # one building


def test_the_budget_stops_on_the_margin_the_success_flag_asks_for():
    cfg = BufferXConfig()
    assert cfg.keypoint_budget.decisive_margin == cfg.ambiguity.min_margin > 0


def test_the_budget_grows_past_a_consensus_whose_margin_is_not_decisive():
    """The budget's stop rule asks for the support margin as well as for inliers. On the corridor the first 400
    keypoints give enough consensus inliers at decisive_inliers 20, led by a margin of 1.1 over a pose one door
    further (seed 0): not a decisive margin, so the scale grows to all 1,000; by inliers alone it stops there (with
    Open3D's voxel order, whose random draws differed, at 200 keypoints and a margin of 1.35)."""
    pair = fooling_pair("door-corridor", TEST_SEED)
    over = [("keypoint_budget", "decisive_inliers", 20)]
    cfg = BufferXConfig.preset("fast").with_overrides(over)
    by_margin = BufferX(cfg, device="cpu").register(pair.source, pair.target)
    by_inliers = BufferX(cfg.with_overrides([("keypoint_budget", "decisive_margin", 0.0)]), device="cpu").register(
        pair.source, pair.target
    )
    assert by_inliers.keypoints_used["middle"] < by_margin.keypoints_used["middle"] == 1000
    assert by_inliers.margin < cfg.keypoint_budget.decisive_margin


def _posts(xs, ys, sizes, heights, rng):
    """Box-shaped posts at (``xs``, ``ys``) (``sizes``: their widths, ``heights``): 4,000 points on the sides of
    each."""
    parts = []
    for x, y, w, h in zip(xs, ys, sizes, heights):
        u = rng.uniform(-0.5, 0.5, (4000, 3)) * (w, w, h)
        face = rng.integers(0, 2, 4000)  # snap one coordinate (x or y) onto a side of the box
        rows = np.arange(4000)
        u[rows, face] = np.sign(u[rows, face]) * w / 2
        parts.append(u + (x, y, h / 2))
    return np.concatenate(parts)


def test_the_repetition_check_sees_a_row_of_identical_posts_and_not_a_row_of_distinct_ones():
    """No networks: the winner is the identity (the cloud against itself). Identical posts every 4 m fit themselves
    shifted by one post; posts of different sizes at irregular places do not."""
    from bufferx_o3d.ambiguity import translated_rivals

    rng = np.random.default_rng(0)
    cfg = BufferXConfig()
    n = 20
    same = _posts(np.arange(n) * 4.0, np.zeros(n), [0.6] * n, [2.0] * n, rng)
    other = _posts(
        np.cumsum(rng.uniform(3.0, 6.0, n)), rng.uniform(-2, 2, n), rng.uniform(0.3, 1.0, n), rng.uniform(1, 3, n), rng
    )
    shifts = cfg.model_copy(update={"ambiguity": cfg.ambiguity.model_copy(update={"repetition_turns": False})})
    periodic = translated_rivals(same, same, np.eye(4), 0.4, shifts, np.random.default_rng(1))
    distinct = translated_rivals(other, other, np.eye(4), 0.4, cfg, np.random.default_rng(1))
    assert periodic.margin < cfg.ambiguity.min_repetition_margin
    assert np.linalg.norm(periodic.shift) == pytest.approx(4.0, abs=0.3)  # one post
    # the row is its own half turn too: with the turns weighed that rival is found as well
    assert (
        translated_rivals(same, same, np.eye(4), 0.4, cfg, np.random.default_rng(1)).margin
        < cfg.ambiguity.min_repetition_margin
    )
    assert distinct.margin >= 2 * cfg.ambiguity.min_repetition_margin
    tiny = translated_rivals(same[:10], same[:10], np.eye(4), 0.4, cfg, np.random.default_rng(1))
    assert tiny.shift is None and tiny.margin == float("inf")  # too few points to tell: no evidence of a repetition


def test_uniform_random_cubes_are_refused_and_open3d_sees_no_pose():
    """10^5 random points in a 1 m cube against another such cube: every placement fits alike. The 'fast' preset's
    solver keeps too few inliers here (no_overlap); 'accurate' finds a winner, and the margin check refuses it."""
    pair = uniform_cubes(100_000, seed=TEST_SEED)
    result = BufferX(BufferXConfig.preset("accurate"), device="cpu").register(pair.source, pair.target)
    _refused_as_ambiguous(result)
    reg = to_registration_result(result, pair.source, pair.target)
    assert reg.fitness == 0.0 and len(reg.correspondence_set) == 0
    assert np.array_equal(np.asarray(reg.transformation), np.eye(4))


def test_without_the_check_the_same_winner_is_a_success(fast):
    off = [("ambiguity", "min_margin", 0.0), ("ambiguity", "min_repetition_margin", 0.0)]
    unchecked = BufferX(BufferXConfig.preset("fast").with_overrides(off), device="cpu")
    pair = fooling_pair("turned-room-90", TEST_SEED)
    refused, bare = fast.register(pair.source, pair.target), unchecked.register(pair.source, pair.target)
    assert not refused.success and bare.success and bare.cause == ""
    assert np.allclose(bare.transformation, refused.rivalry.winner.transformation)
    assert bare.margin == pytest.approx(refused.margin)
    assert not score_registration(bare.transformation, pair.T_gt, pair.criteria).success  # a silent wrong pose


def test_a_pipelines_global_registration_of_an_ambiguous_pair_is_no_pose():
    """What the loop closures receive: fitness 0 and no correspondences, which they reject."""
    pair = fooling_pair("turned-room-90", TEST_SEED)
    closure = make_global_registration("bufferx", "fast", device="cpu")(pair.source, pair.target)
    assert closure.fitness == 0.0 and len(closure.correspondence_set) == 0
    assert np.array_equal(np.asarray(closure.transformation), np.eye(4))


def test_a_distinct_pose_is_decisive_and_carries_its_runner_up(fast):
    (ds,) = get_suite("sim", ["3dmatch"], None, 1, TEST_SEED)
    pair = ds.load(0)
    result = fast.register(pair.source, pair.target)
    assert result.success and score_registration(result.transformation, pair.T_gt, pair.criteria, pair.info).success
    assert result.margin >= 2 * BufferXConfig().ambiguity.min_margin
    assert result.rivalry.winner.num_inliers > result.runner_up.num_inliers
    assert "runner-up" not in result.message


def test_the_cli_json_says_ambiguous_and_exits_1(tmp_path):
    pair = fooling_pair("turned-room-90", TEST_SEED)
    np.save(tmp_path / "a.npy", pair.source)
    np.save(tmp_path / "b.npy", pair.target)
    out = subprocess.run(
        [sys.executable, "-m", "bufferx_o3d.cli", "register", str(tmp_path / "a.npy"), str(tmp_path / "b.npy")]
        + ["--preset", "fast", "--threads", "1", "--json"],
        capture_output=True,
        text=True,
        check=False,
    )
    info = json.loads(out.stdout)
    assert out.returncode == 1 and not info["success"] and info["cause"] == "ambiguous"
    assert np.array_equal(info["transformation"], np.eye(4)) and info["runner_up"]["num_inliers"] > 0
    assert info["margin"] < BufferXConfig().ambiguity.min_margin


def test_the_shift_histogram_counts_every_pair_and_holds_only_their_keys():
    """The histogram of the repetition check's differences, chunk by chunk, is the one of all pairs at once (the
    same bins, counts and order: most votes first, ties in lexicographic order), and what it holds at a time is a
    fraction of the pairs' differences."""
    import tracemalloc

    from bufferx_o3d.ambiguity import shift_histogram

    def all_at_once(ds, dq, min_shift, bin_):
        diff = (dq[None, :, :] - ds[:, None, :]).reshape(-1, 3)
        diff = diff[np.einsum("ij,ij->i", diff, diff) > min_shift**2]
        bins, counts = np.unique(np.floor(diff / bin_).astype(np.int64), axis=0, return_counts=True)  # lexicographic
        order = np.argsort(-counts, kind="stable")
        return bins[order], counts[order]

    rng = np.random.default_rng(0)
    for n, m, chunk in ((300, 200, 64 * 200), (7, 90, 3 * 90), (50, 50, 100_000)):
        ds = np.round(rng.normal(size=(n, 3)) * 4)  # whole metres: many equal differences, peaks and ties
        dq = np.round(rng.normal(size=(m, 3)) * 4) + [3.0, -1.0, 0.0]
        cells, counts = shift_histogram(ds, dq, 0.4, 2.0, chunk=chunk)
        bins, expected = all_at_once(ds, dq, 2.0, 0.4)
        assert np.array_equal(cells, bins) and np.array_equal(counts, expected)
        for top in (1, 5, 33, len(bins) + 10):  # the first `top` of the same order, ties at the cut included
            head, votes = shift_histogram(ds, dq, 0.4, 2.0, chunk=chunk, top=top)
            assert np.array_equal(head, bins[:top]) and np.array_equal(votes, expected[:top])
    assert len(shift_histogram(ds, dq, 0.4, 1e6)[0]) == 0  # no pair that long
    ds, dq = rng.normal(size=(1500, 3)) * 10, rng.normal(size=(1500, 3)) * 10  # the presets' 1,500 points a cloud
    tracemalloc.start()
    try:
        shift_histogram(ds, dq, 1.0, 2.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # 30 MB here (the keys and their sort); the differences of all pairs at once, their bins and copies took 170 MB
    assert peak < 1500 * 1500 * 8 * 3.5


def test_the_repetition_check_sees_a_square_of_identical_posts_under_a_quarter_turn_and_not_an_irregular_one():
    """No networks: the winner is the identity. Four identical posts at the corners of a square fit themselves turned
    by 90 deg about the vertical (no translation does: the square's side is inside the shortest shift weighed), and
    with the turns off the check sees no rival; posts of different sizes at irregular places fit no turn."""
    from bufferx_o3d.ambiguity import translated_rivals

    rng = np.random.default_rng(0)
    cfg = BufferXConfig()
    corners = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]) * 1.1
    square = _posts(corners[:, 0], corners[:, 1], [0.6] * 4, [2.0] * 4, rng)
    irregular = _posts(
        rng.uniform(-4, 4, 8), rng.uniform(-4, 4, 8), rng.uniform(0.3, 1.0, 8), rng.uniform(1, 3, 8), rng
    )
    turned = translated_rivals(square, square, np.eye(4), 0.4, cfg, np.random.default_rng(1))
    assert turned.margin < cfg.ambiguity.min_repetition_margin
    assert turned.turn_deg in (90.0, 180.0, 270.0)
    off = cfg.model_copy(update={"ambiguity": cfg.ambiguity.model_copy(update={"repetition_turns": False})})
    unturned = translated_rivals(square, square, np.eye(4), 0.4, off, np.random.default_rng(1))
    assert unturned.margin >= 2 * cfg.ambiguity.min_repetition_margin
    distinct = translated_rivals(irregular, irregular, np.eye(4), 0.4, cfg, np.random.default_rng(1))
    assert distinct.margin >= 2 * cfg.ambiguity.min_repetition_margin


def test_the_repetition_check_settles_only_the_placements_that_could_come_near_the_bar(monkeypatch):
    """No networks: the winner is the identity. Posts of different sizes at irregular places: the far placements
    the histogram proposes put few points within ICP's reach, and the check leaves them unsettled (fewer ICP steps)
    with the same verdict as settling every one; a row of identical posts is still seen one post off."""
    import bufferx_o3d.ambiguity as ambiguity

    steps = []
    kabsch = ambiguity.kabsch
    monkeypatch.setattr(ambiguity, "kabsch", lambda *a: steps.append(1) or kabsch(*a))
    rng = np.random.default_rng(0)
    cfg = BufferXConfig()
    every = cfg.model_copy(update={"ambiguity": cfg.ambiguity.model_copy(update={"repetition_settle_factor": 0.0})})
    n = 20
    same = _posts(np.arange(n) * 4.0, np.zeros(n), [0.6] * n, [2.0] * n, rng)
    other = _posts(
        np.cumsum(rng.uniform(3.0, 6.0, n)), rng.uniform(-2, 2, n), rng.uniform(0.3, 1.0, n), rng.uniform(1, 3, n), rng
    )
    counted = {}
    for name, c in (("gated", cfg), ("every", every)):
        steps.clear()
        rep = ambiguity.translated_rivals(other, other, np.eye(4), 0.4, c, np.random.default_rng(1))
        counted[name] = (len(steps), rep.margin)
        row = ambiguity.translated_rivals(same, same, np.eye(4), 0.4, c, np.random.default_rng(1))
        assert row.margin < cfg.ambiguity.min_repetition_margin
    assert counted["gated"][0] < counted["every"][0]
    assert min(counted["gated"][1], counted["every"][1]) >= 2 * cfg.ambiguity.min_repetition_margin


def test_without_the_rivals_fit_the_verdicts_and_margins_stay_and_the_runner_up_is_not_refined(monkeypatch):
    """``ambiguity.fit_rivals`` off (the pipelines' registrations): the same pose, success and support margin on a
    distinct pair, the same refusal of a room against its own quarter turn, the same repetition margins; the runner-up
    is not refined (one refinement per registration, the winner's) and its fitness is NaN."""
    import bufferx_o3d.ambiguity as ambiguity
    import bufferx_o3d.pipeline as pipeline

    refined = []
    for module in (ambiguity, pipeline):
        original = module.refine_pose
        monkeypatch.setattr(module, "refine_pose", lambda *a, _f=original, **k: refined.append(1) or _f(*a, **k))
    unfit = BufferXConfig.preset("fast")  # the fast preset does not fit the rivals
    assert not unfit.ambiguity.fit_rivals
    fast = unfit.with_overrides([("ambiguity", "fit_rivals", True)])
    (ds,) = get_suite("sim", ["3dmatch"], None, 1, TEST_SEED)
    pair = ds.load(0)
    turned = fooling_pair("turned-room-90", TEST_SEED)
    results = {}
    for name, cfg in (("fit", fast), ("unfit", unfit)):
        bx = BufferX(cfg, device="cpu")
        refined.clear()
        results[name] = bx.register(pair.source, pair.target), len(refined), bx.register(turned.source, turned.target)
    (a, n_fit, room_a), (b, n_unfit, room_b) = results["fit"], results["unfit"]
    assert a.success and b.success and np.array_equal(a.transformation, b.transformation) and a.margin == b.margin
    assert a.runner_up is not None and np.isfinite(a.runner_up.fitness) and np.isnan(b.runner_up.fitness)
    assert (n_fit, n_unfit) == (2, 1)
    _refused_as_ambiguous(room_b)
    assert room_a.margin == room_b.margin
    # the repetition check draws its own random points: its margin does not depend on the fits drawing theirs
    assert a.rivalry.repetition_margin == b.rivalry.repetition_margin
    assert room_a.rivalry.repetition_margin == room_b.rivalry.repetition_margin
