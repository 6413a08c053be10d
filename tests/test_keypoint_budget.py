"""The coarse-to-fine keypoint budget: resumable FPS, the levels, and registrations that stop early on easy pairs
and grow to every N_FPS keypoint when the consensus is never decisive."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.benchmark.methods import MethodOptions, bufferx_config
from bufferx_o3d.config import KeypointBudgetConfig
from bufferx_o3d.io import read_point_cloud, to_open3d
from bufferx_o3d.keypoint_budget import budget_levels
from bufferx_o3d.sampling import FarthestPointSampler, nearest_neighbours, random_subset
from bufferx_o3d.transforms import rotation_error, translation_error
from bufferx_o3d.weights import bundled_weights_available

from conftest import shared_data

needs_weights = pytest.mark.skipif(not bundled_weights_available(), reason="bundled weights not present")


@pytest.mark.parametrize(
    "total, initial, growth, levels",
    [
        (1250, 300, 2.0, [300, 600, 1250]),  # 1200 would add less than half a step before 1250: merged
        (1000, 250, 2.0, [250, 500, 1000]),
        (1250, 100, 2.0, [100, 200, 400, 800, 1250]),
        (1250, 100, 3.0, [100, 300, 1250]),  # 900 -> 1250 is less than half a step of 3x
        (1250, None, 2.0, [1250]),
        (1250, 2000, 2.0, [1250]),
    ],
)
def test_budget_levels(total, initial, growth, levels):
    assert budget_levels(total, KeypointBudgetConfig(initial=initial, growth=growth)) == levels


def test_sampler_prefixes_are_the_farthest_point_samples_open3d_draws(room_pair):
    cloud = room_pair[0]
    n, cand = 600, 8
    sampler = FarthestPointSampler(cloud, n, np.random.default_rng(3), cand)
    coarse = sampler.take(150)
    full = sampler.take(n)
    assert np.array_equal(full[:150], coarse)
    # Open3D's FPS on the same candidates from the same start (the same rng draws) picks the same set
    rng = np.random.default_rng(3)
    candidates = random_subset(cloud, cand * n, rng)
    ref = np.asarray(
        to_open3d(candidates).farthest_point_down_sample(n, start_index=int(rng.integers(len(candidates)))).points
    )
    shared = len(set(map(tuple, ref)) & set(map(tuple, full)))
    assert shared >= 0.98 * n
    # a prefix covers the cloud as a farthest point sample does: its covering radius is well below a random subset's
    cover_prefix = nearest_neighbours(coarse, candidates)[1].max()
    cover_random = nearest_neighbours(random_subset(candidates, 150, np.random.default_rng(0)), candidates)[1].max()
    assert cover_prefix < 0.6 * cover_random


def test_sampler_on_a_cloud_smaller_than_the_budget_returns_every_point_once():
    pts = np.random.default_rng(0).random((90, 3))
    sampler = FarthestPointSampler(pts, 200, np.random.default_rng(1), 8)
    first = sampler.take(30)
    every = sampler.take(200)
    assert len(every) == 90 and np.array_equal(every[:30], first)
    assert len(np.unique(every, axis=0)) == 90


def test_full_methods_switch_the_budget_off():
    on, off = bufferx_config("bufferx", MethodOptions()), bufferx_config("bufferx-full", MethodOptions())
    assert on.keypoint_budget.initial is not None and off.keypoint_budget.initial is None
    assert off.model_dump(exclude={"keypoint_budget"}) == on.model_dump(exclude={"keypoint_budget"})
    fast = bufferx_config("bufferx-fast-full", MethodOptions())
    assert fast.keypoint_budget.initial is None and fast.scales == ("middle",)


@needs_weights
def test_budget_stops_early_on_the_real_3dmatch_pair_and_the_reference_takes_every_keypoint():
    folder = shared_data("3dmatch_pair")
    src, tgt = read_point_cloud(folder / "source.ply"), read_point_cloud(folder / "target.ply")
    T = np.loadtxt(folder / "gt.txt")
    cfg = BufferXConfig()
    budget = BufferX(cfg).register(src, tgt)
    reference = BufferX(cfg.with_overrides((("keypoint_budget", "initial", None),))).register(src, tgt)
    n = cfg.patch.num_keypoints
    assert reference.keypoints_used == {s: n for s in cfg.scales}
    assert set(budget.keypoints_used) == set(cfg.scales)
    assert sum(budget.keypoints_used.values()) <= 0.5 * sum(reference.keypoints_used.values())
    for r in (budget, reference):
        assert r.success and translation_error(r.transformation, T) < 0.15 and rotation_error(r.transformation, T) < 7


@needs_weights
def test_a_never_decisive_consensus_grows_every_scale_to_all_keypoints(room_pair):
    src, tgt, T = room_pair
    cfg = BufferXConfig(
        keypoint_budget=KeypointBudgetConfig(initial=100, decisive_inliers=10**6), patch={"num_keypoints": 400}
    )
    r = BufferX(cfg).register(src, tgt)
    assert r.keypoints_used == {s: 400 for s in cfg.scales}
    assert r.success and translation_error(r.transformation, T) < 0.3 and rotation_error(r.transformation, T) < 15
