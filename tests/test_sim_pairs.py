"""Pair rules (distance, overlap, heterogeneous) and sequences: the ground truth agrees with the poses."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d.sim import generate_pairs, generate_sequence, get_preset, list_presets
from bufferx_o3d.sim.overlap import compute_overlap
from bufferx_o3d.sim.pairs import overlap_ok, pairs_by_distance
from bufferx_o3d.transforms import relative_pose, transform_points

ALL_PRESETS = [
    "3dmatch-like",
    "3dlomatch-like",
    "scannetpp-iphone-like",
    "scannetpp-faro-like",
    "tiers-like",
    "kitti-like",
    "wod-like",
    "kaist-like",
    "mit-like",
    "oxford-like",
    "eth-like",
    "objects-like",
    "tiers-hetero-like",
    "kaist-hetero-like",
]


def test_every_named_preset_exists_with_table_a2_criteria():
    assert sorted(list_presets()) == sorted(ALL_PRESETS)
    for name in ALL_PRESETS:
        p = get_preset(name)
        assert p.describe()["preset"] == name
    assert get_preset("kitti-like").criteria == {"rte": 2.0, "rre": 5.0}
    assert get_preset("eth-like").criteria == {"rte": 0.3, "rre": 2.0}
    assert get_preset("mit-like").tau_dist == 5.0 and get_preset("oxford-like").tau_dist == 5.0
    assert get_preset("kaist-like").tau_dist == 10.0 and get_preset("wod-like").tau_dist == 10.0
    assert get_preset("scannetpp-iphone-like").overlap[0] == 0.4


def test_distance_rule_chains_frames_tau_apart():
    pos = np.stack([np.arange(0.0, 50.0, 0.7), np.zeros(72), np.zeros(72)], axis=1)
    pairs = pairs_by_distance(pos, 10.0)
    assert pairs[0][0] == 0 and all(j == pairs[k + 1][0] for k, (_, j) in enumerate(pairs[:-1]))
    for i, j in pairs:
        d = np.linalg.norm(pos[j] - pos[i])
        assert d >= 10.0 and np.linalg.norm(pos[j - 1] - pos[i]) < 10.0
    assert overlap_ok(0.2, (0.1, 0.3)) and not overlap_ok(0.3, (0.1, 0.3)) and overlap_ok(0.3, (0.3, 1.01))
    with pytest.raises(ValueError, match="tau"):
        pairs_by_distance(pos, 0.0)


@pytest.mark.parametrize("name", ["kitti-like", "mit-like", "kaist-hetero-like"])
def test_distance_presets(name):
    preset = get_preset(name)
    pairs = generate_pairs(name, 2, seed=1)
    assert len(pairs) == 2
    for p in pairs:
        Ts, Tt = np.array(p.meta["T_world_source"]), np.array(p.meta["T_world_target"])
        np.testing.assert_allclose(p.T_gt, relative_pose(Ts, Tt), atol=1e-12)
        assert np.linalg.norm(Ts[:3, 3] - Tt[:3, 3]) >= preset.tau_dist
        assert p.criteria == preset.criteria and 0.0 < p.overlap <= 1.0
        assert p.overlap == pytest.approx(compute_overlap(p.source, p.target, p.T_gt, preset.overlap_voxel), abs=1e-4)
        if preset.heterogeneous:
            assert p.meta["source_sensor"] != p.meta["target_sensor"]
        else:
            assert p.meta["source_sensor"] == p.meta["target_sensor"] == preset.sensors[0]


@pytest.mark.parametrize("name", ["eth-like", "objects-like"])
def test_overlap_presets(name):
    preset = get_preset(name)
    for p in generate_pairs(name, 1, seed=2):
        assert p.overlap >= preset.overlap[0]
        moved = transform_points(p.T_gt, p.source)
        assert compute_overlap(moved, p.target, np.eye(4), preset.overlap_voxel) == pytest.approx(p.overlap, abs=1e-4)


def test_sequence_poses_and_bad_names():
    seq = generate_sequence("oxford-like", 4, seed=3)
    assert len(seq.scans) == len(seq.poses) == 4
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(seq.poses, seq.poses[1:])]
    assert np.allclose(steps, 0.1, atol=0.03)
    assert all(s.shape[1] == 3 and len(s) > 1000 for s in seq.scans)
    assert seq.meta["sensor"]["name"] == "os1_64"
    with pytest.raises(ValueError, match="unknown simulator preset"):
        generate_sequence("kitty", 3)
    with pytest.raises(ValueError, match="n_frames"):
        generate_sequence("kitti-like", 0)
