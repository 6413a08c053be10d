"""Training data: ground-truth yaw of matched patches, patch-pair extraction, shards and batches."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.patch_embedder import extract_patches
from bufferx_o3d.sampling import farthest_point_sampling
from bufferx_o3d.train.data import (
    PatchPairs,
    extract_patch_pairs,
    gt_yaw_offset,
    load_shards,
    random_rotation,
    read_shard,
    rotate_about_z,
    sample_batch,
    save_shard,
)
from bufferx_o3d.transforms import transform_points

W = BufferXConfig().patch.sectors


def _chamfer(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    d = torch.cdist(a, b)
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


def _exact_copy_pairs(room_pair, seed: int = 0) -> PatchPairs:
    """Patches of a cloud and of a rigidly moved exact copy of it, around corresponding keypoints."""
    source = room_pair[0]
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = random_rotation(rng), rng.normal(size=3)
    target = transform_points(T, source)
    cfg = BufferXConfig().patch
    kp = farthest_point_sampling(source, 24, rng)
    pp = extract_patches(source, kp, 0.15, cfg, rng)
    pq = extract_patches(target, transform_points(T, kp), 0.15, cfg, rng, viewpoint=T[:3, 3])
    assert (pp.counts < cfg.num_patch_points).all()  # every neighbour is in both patches
    d, agree = gt_yaw_offset(pp.rotations.numpy(), pq.rotations.numpy(), T[:3, :3], W)
    n = len(kp)
    return PatchPairs(
        source=pp.points.numpy().astype(np.float16),
        target=pq.points.numpy().astype(np.float16),
        yaw=d,
        axis_agreement=agree,
        keypoints=kp.astype(np.float32),
        radius=np.full(n, 0.15, np.float32),
        pair_id=np.zeros(n, np.int64),
    )


def _turned_chamfer(P: torch.Tensor, Q: torch.Tensor, yaw: torch.Tensor, extra_sectors: float) -> torch.Tensor:
    return _chamfer(rotate_about_z(P, (yaw + extra_sectors) * (2 * math.pi / W)), Q)


def _assert_yaw_fits(P: torch.Tensor, Q: torch.Tensor, yaw: torch.Tensor) -> None:
    """Turning P by d* fits Q (patch units, radius 1) better than turning it one sector more or less."""
    at = _turned_chamfer(P, Q, yaw, 0.0)
    assert at.median() < 0.005
    assert ((at < _turned_chamfer(P, Q, yaw, 1.0)) & (at < _turned_chamfer(P, Q, yaw, -1.0))).float().mean() > 0.9
    assert _turned_chamfer(P, Q, yaw, W / 2).median() > 10 * at.median()


def test_gt_yaw_turns_the_source_patch_onto_the_target_patch(room_pair):
    pairs = _exact_copy_pairs(room_pair)
    # Neighbours are drawn again with replacement to fill a patch, so the two PCA axes differ a little.
    assert np.median(pairs.axis_agreement) > 0.9999 and pairs.axis_agreement.min() > 0.99
    assert ((pairs.yaw >= 0) & (pairs.yaw < W)).all()
    _assert_yaw_fits(
        torch.from_numpy(pairs.source.astype(np.float32)),
        torch.from_numpy(pairs.target.astype(np.float32)),
        torch.from_numpy(pairs.yaw),
    )


def test_random_yaw_augmentation_keeps_the_ground_truth_consistent(room_pair):
    pairs = _exact_copy_pairs(room_pair, seed=1)
    batch = sample_batch(pairs, 16, W, np.random.default_rng(0), random_yaw=True)
    _assert_yaw_fits(batch["source"], batch["target"], batch["yaw"])
    assert not torch.allclose(batch["yaw"], torch.from_numpy(pairs.yaw[:16]))


def test_extracted_patch_pairs_on_a_simulated_pair(room_pair):
    source, target, T_gt = room_pair
    cfg = BufferXConfig()
    pairs = extract_patch_pairs(source, target, T_gt, cfg, np.random.default_rng(0), num_keypoints=96, pair_id=7)
    n = len(pairs)
    assert n > 48
    assert pairs.source.shape == pairs.target.shape == (n, cfg.patch.num_patch_points, 3)
    assert pairs.source.dtype == np.float16 and (pairs.pair_id == 7).all()
    assert np.abs(pairs.source.astype(np.float32)).max() <= 1.0 + 1e-3
    assert len(np.unique(pairs.radius)) == 4
    # The ground truth must agree with the geometry far more often than chance (3 of 20 shifts).
    good = pairs.axis_agreement > 0.95
    P = torch.from_numpy(pairs.source[good].astype(np.float32))
    Q = torch.from_numpy(pairs.target[good].astype(np.float32))
    ch = torch.stack([_chamfer(rotate_about_z(P, torch.full((len(P),), 2 * math.pi * k / W)), Q) for k in range(W)], 1)
    off = (ch.argmin(dim=1).numpy() - pairs.yaw[good] + W / 2) % W - W / 2
    assert (np.abs(off) <= 1).mean() > 0.35


def test_extract_patch_pairs_rejects_bad_input(room_pair):
    source, target, _ = room_pair
    with pytest.raises(ValueError, match="T_gt"):
        extract_patch_pairs(source, target, np.eye(3), BufferXConfig(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="radius_range"):
        extract_patch_pairs(source, target, np.eye(4), BufferXConfig(), np.random.default_rng(0), radius_range=(1, 0.5))


def test_shards_round_trip_and_errors(room_pair, tmp_path):
    pairs = _exact_copy_pairs(room_pair)
    save_shard(pairs, tmp_path / "cache" / "a.npz")
    save_shard(pairs.subset(np.arange(5)), tmp_path / "cache" / "b.npz")
    back = load_shards(tmp_path / "cache")
    assert len(back) == len(pairs) + 5
    assert np.array_equal(back.source[: len(pairs)], pairs.source)
    with pytest.raises(FileNotFoundError, match="not found"):
        load_shards(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no patch-pair shards"):
        load_shards(tmp_path / "empty")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a patch-pair shard"):
        read_shard(tmp_path / "other.npz")
