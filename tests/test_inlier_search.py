import numpy as np
import torch

from bufferx_o3d.inlier_search import ScaleMatches, consensus_maximization, mutual_matching, pairwise_transforms
from bufferx_o3d.solvers import kabsch, solve_consensus, solve_ransac

from conftest import apply, random_rotation, rigid


def make_matches(rng, T, n, outlier_share, name):
    """Matches whose per-match hypotheses are exact for inliers and random for outliers."""
    src = rng.uniform(-5, 5, size=(n, 3))
    tgt = apply(T, src)
    out = rng.random(n) < outlier_share
    tgt[out] = rng.uniform(-5, 5, size=(out.sum(), 3))
    R = np.repeat(T[None, :3, :3], n, axis=0)
    R[out] = np.stack([random_rotation(rng) for _ in range(out.sum())])
    t = tgt - np.einsum("nij,nj->ni", R, src)
    return ScaleMatches(name, src, tgt, R, t, np.ones(n)), ~out


def test_consensus_recovers_a_known_transform_with_90_percent_outliers():
    rng = np.random.default_rng(0)
    T = rigid(rng, 3.0)
    scales = [make_matches(rng, T, 400, 0.9, s) for s in ("global", "middle", "local")]
    matches = [m for m, _ in scales]
    truth = np.concatenate([ok for _, ok in scales])
    src, tgt, mask = consensus_maximization(matches, base=0.05, range_slope=0.01)
    assert mask.sum() >= truth.sum() * 0.95
    assert (mask & ~truth).sum() <= 0.05 * mask.sum()  # almost no outlier survives
    T_hat, inl = solve_ransac(src[mask], tgt[mask], 0.05, 1000, 0.999, seed=0)
    assert np.abs(T_hat - T).max() < 1e-6
    T_c, _ = solve_consensus(src[mask], tgt[mask], 0.05)
    assert np.abs(T_c - T).max() < 1e-6


def test_mutual_matching_keeps_only_reciprocal_nearest_neighbours():
    d = torch.nn.functional.normalize(torch.randn(50, 32), dim=1)
    perm = torch.randperm(50)
    noisy = torch.nn.functional.normalize(d[perm] + 0.01 * torch.randn(50, 32), dim=1)
    i, j = mutual_matching(d, noisy)
    assert len(i) == 50 and torch.equal(perm[j], i)


def test_pairwise_transform_from_reference_frames_and_yaw():
    rng = np.random.default_rng(1)
    T = rigid(rng)
    Rp = torch.from_numpy(np.stack([random_rotation(rng) for _ in range(5)]))
    yaw_sectors = torch.tensor([0.0, 2.0, 5.5, 13.0, 19.0])
    # R_q chosen so that R_q R_gt R_p^T is the yaw rotation: R_q = R_yaw R_p R_gt^T
    from bufferx_o3d.networks import yaw_rotation

    Rq = yaw_rotation(yaw_sectors, 20) @ Rp @ torch.from_numpy(T[:3, :3].T).expand(5, 3, 3)
    p = rng.normal(size=(5, 3))
    q = apply(T, p)
    R, t = pairwise_transforms(Rp, Rq, p, q, yaw_sectors, 20)
    assert np.abs(R - T[:3, :3]).max() < 1e-9
    assert np.abs(t - T[:3, 3]).max() < 1e-9


def test_kabsch_is_exact_on_clean_correspondences():
    rng = np.random.default_rng(2)
    T = rigid(rng)
    src = rng.normal(size=(30, 3))
    assert np.abs(kabsch(src, apply(T, src)) - T).max() < 1e-9
