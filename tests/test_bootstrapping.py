import numpy as np
import pytest
import torch

from bufferx_o3d.bootstrapping import (
    PrincipalAxes,
    density_aware_radii,
    estimate,
    principal_axes,
    voxel_size_from_sphericity,
)
from bufferx_o3d.config import BootstrappingConfig


def room_like(rng, n=40000, size=(6.0, 5.0, 3.0)):
    """Points on the six faces of a box room (spheric: no thin axis)."""
    sx, sy, sz = size
    face = rng.integers(6, size=n)
    u, v = rng.random(n), rng.random(n)
    pts = np.stack([u * sx, v * sy, rng.random(n) * sz], 1)
    pts[face == 0, 0] = 0
    pts[face == 1, 0] = sx
    pts[face == 2, 1] = 0
    pts[face == 3, 1] = sy
    pts[face == 4, 2] = 0
    pts[face == 5, 2] = sz
    return pts


def disc_like(rng, n=40000, extent=6.0, height=3.0):
    """A LiDAR-like disc: mostly ground plus a few low walls, same horizontal extent."""
    pts = np.stack([rng.random(n) * extent, rng.random(n) * extent, rng.normal(0, 0.02, n)], 1)
    walls = rng.random(n) < 0.04
    pts[walls, 2] = rng.random(walls.sum()) * height * 0.2
    return pts


def test_voxel_rule_picks_its_coefficient_by_sphericity():
    # Eq. 3: v = kappa sqrt(s) with the spread s along v3 and kappa chosen by sphericity (paper: 0.10 spheric,
    # 0.15 disc); the official code's v = alpha sqrt(s) / 100 (alpha 1.5 spheric, 1.0 disc). A room of 60 m is
    # spheric, a LiDAR-like disc of the same extent is not; the disc's smaller spread gives it the smaller voxel
    # under both rules, and at equal spread the coefficients' ratio decides.
    rng = np.random.default_rng(0)
    extent = 60.0
    room = room_like(rng, size=(extent, extent, extent / 2))
    disc = disc_like(rng, extent=extent, height=extent / 2)
    a_room, a_disc = principal_axes(room), principal_axes(disc)
    for rule, spheric, flat, scale in (("paper", 0.10, 0.15, 1.0), ("official", 1.5, 1.0, 0.01)):
        cfg = BootstrappingConfig(voxel_rule=rule)
        assert a_room.sphericity >= cfg.tau_v > a_disc.sphericity
        v_room = voxel_size_from_sphericity(a_room, cfg)
        v_disc = voxel_size_from_sphericity(a_disc, cfg)
        assert v_room == pytest.approx(spheric * scale * np.sqrt(a_room.spread), rel=1e-12)
        assert v_disc == pytest.approx(flat * scale * np.sqrt(a_disc.spread), rel=1e-12)
        assert a_disc.spread < a_room.spread and v_disc < v_room
        same_spread = PrincipalAxes(a_disc.eigenvalues, a_disc.eigenvectors, a_room.spread)
        assert voxel_size_from_sphericity(same_spread, cfg) / v_room == pytest.approx(flat / spheric, rel=1e-12)
    # the metric floor
    tiny = PrincipalAxes(a_room.eigenvalues, a_room.eigenvectors, 1e-12)
    assert voxel_size_from_sphericity(tiny, BootstrappingConfig()) == BootstrappingConfig().min_voxel_size


def test_radius_matches_brute_force_neighbour_share():
    rng = np.random.default_rng(1)
    pts = room_like(rng, n=6000)
    cfg = BootstrappingConfig(num_radius_points=300, max_radius_support=6000)
    radii = density_aware_radii(pts, cfg, np.random.default_rng(2))
    assert radii["local"] < radii["middle"] < radii["global"]
    # brute force: mean share of all points within r, over random query points
    q = pts[rng.choice(len(pts), 400, replace=False)]
    d = np.linalg.norm(q[:, None, :] - pts[None, :, :], axis=-1)
    for name, tau in zip(("global", "middle", "local"), cfg.tau_radius):
        share = (d <= radii[name]).mean()
        assert share == pytest.approx(tau, rel=0.35), (name, share, tau)


@pytest.mark.parametrize(
    "taus, r_max", [((0.05, 0.02, 0.005), 5.0), ((0.3, 0.3, 0.001), 5.0), ((0.05, 0.02, 0.005), 0.4)]
)
def test_radii_are_exactly_the_tau_quantiles_of_the_query_support_distances(taus, r_max):
    """The selection (largest rank first, then the smaller ones among the distances below it) gives the sorted
    distances' entries, repeated shares and the r_max truncation included."""
    from bufferx_o3d.sampling import farthest_point_sampling, random_subset

    pts = room_like(np.random.default_rng(5), n=5000)
    cfg = BootstrappingConfig(tau_radius=taus, r_max=r_max, num_radius_points=300, max_radius_support=2000)
    radii = density_aware_radii(pts, cfg, np.random.default_rng(6))
    rng = np.random.default_rng(6)  # the same draws, ranked by a full sort
    q = torch.from_numpy(farthest_point_sampling(pts, cfg.num_radius_points, rng, cfg.radius_fps_candidates)).float()
    s = torch.from_numpy(random_subset(pts, cfg.max_radius_support, rng)).float()
    d = np.sort(torch.cdist(q, s).numpy().ravel())  # the same distances as the estimate's
    for name, tau in zip(("global", "middle", "local"), taus):
        expected = min(float(d[int(round(tau * (len(d) - 1)))]), r_max)
        assert radii[name] == pytest.approx(expected, rel=1e-6), name


def test_radius_truncated_at_r_max():
    rng = np.random.default_rng(3)
    pts = rng.random((3000, 3)) * 500.0  # very sparse
    cfg = BootstrappingConfig(r_max=5.0, num_radius_points=200)
    radii = density_aware_radii(pts, cfg, rng)
    assert max(radii.values()) <= 5.0


def test_estimate_flags_gravity_for_flat_lidar_like_pairs_only():
    rng = np.random.default_rng(4)
    disc = disc_like(rng, extent=80.0, height=10.0)
    room = room_like(rng, size=(6, 5, 3))
    cfg = BootstrappingConfig()
    assert estimate(disc - disc.mean(0), disc[::-1] - disc.mean(0), cfg).gravity_aligned
    assert not estimate(room - room.mean(0), room - room.mean(0), cfg).gravity_aligned


def test_estimate_is_fast_on_a_million_points():
    import time

    rng = np.random.default_rng(5)
    big = room_like(rng, n=1_000_000, size=(20, 15, 4))
    t0 = time.perf_counter()
    boot = estimate(big - big.mean(0), big[:500_000] - big.mean(0), BootstrappingConfig())
    assert time.perf_counter() - t0 < 30  # a loose bound: seconds, not minutes
    assert 0 < boot.voxel_size < 1 and boot.radii["global"] > boot.radii["local"]


def test_radii_select_the_quantiles_in_the_distances_own_buffer():
    """The selection partitions the distances where torch wrote them: no copy of the N_r x support distances
    (40 MB for the presets' 10 M) is made beside them (numpy's allocations are what tracemalloc sees; torch's
    buffer is not among them)."""
    import tracemalloc

    pts = room_like(np.random.default_rng(5), n=5000)
    cfg = BootstrappingConfig(num_radius_points=300, max_radius_support=2000)  # 600,000 distances, 2.4 MB
    tracemalloc.start()
    try:
        density_aware_radii(pts, cfg, np.random.default_rng(6))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 300 * 2000 * 4 / 4


@pytest.mark.parametrize("make", [room_like, disc_like])
def test_estimate_without_radii_decides_the_rest_alike_and_leaves_the_rng_where_the_estimate_would(make):
    """A caller whose patch radius is fixed (the place descriptor's, after ``for_reference``) skips the radius
    estimate; the voxel size, the gravity test, the voxelized cloud and the next random draws are those of a full
    estimate, so its keypoints and descriptors do not change."""
    cloud = make(np.random.default_rng(7))
    cloud = cloud - cloud.mean(0)
    cfg = BootstrappingConfig()
    full_rng, skip_rng = np.random.default_rng(11), np.random.default_rng(11)
    full = estimate(cloud, cloud, cfg, full_rng)
    skip = estimate(cloud, cloud, cfg, skip_rng, radii=False)
    assert full.radii and skip.radii == {}
    assert (skip.voxel_size, skip.gravity_aligned) == (full.voxel_size, full.gravity_aligned)
    np.testing.assert_array_equal(skip.larger_voxelized, full.larger_voxelized)
    np.testing.assert_array_equal(skip_rng.integers(1 << 30, size=8), full_rng.integers(1 << 30, size=8))


def test_a_place_descriptor_at_a_fixed_radius_is_the_one_the_full_estimate_gives():
    from bufferx_o3d.pipelines.place_recognition import BufferXPlaceDescriptor

    rng = np.random.default_rng(3)
    scan, reference = disc_like(rng, extent=40.0, height=8.0), disc_like(rng, extent=40.0, height=8.0)
    fixed = BufferXPlaceDescriptor().for_reference(reference)
    assert fixed.config.radius is not None

    class Unskipped(BufferXPlaceDescriptor):  # the radius estimated and discarded, as before
        def patch_descriptors(self, points):
            import bufferx_o3d.bootstrapping as boot

            original = boot.estimate
            boot.estimate = lambda *a, radii=True, **k: original(*a, **k)
            try:
                return super().patch_descriptors(points)
            finally:
                boot.estimate = original

    before = Unskipped(fixed.config, fixed.registrar)
    np.testing.assert_array_equal(fixed.describe(scan), before.describe(scan))


def test_the_clouds_are_voxelized_in_voxel_order_with_open3ds_voxels():
    """The registration's voxel grid is Open3D's (the same centroids) but stored sorted by voxel, so the random
    draws that follow do not depend on Open3D's hash-map order."""
    from bufferx_o3d.io import to_open3d

    rng = np.random.default_rng(3)
    src, tgt = room_like(rng, 20000), room_like(rng, 15000)
    src, tgt = src - src.mean(axis=0), tgt - tgt.mean(axis=0)
    boot = estimate(src, tgt, BootstrappingConfig(), np.random.default_rng(0))
    for cloud, down in zip((src, tgt), boot.voxelized(src, tgt)):
        lo, v = cloud.min(axis=0), boot.voxel_size
        ref = np.asarray(to_open3d(cloud - lo).voxel_down_sample(v).points) + lo
        assert len(down) == len(ref) and not np.array_equal(down, ref)  # Open3D's order differs
        np.testing.assert_allclose(np.unique(down.round(9), axis=0), np.unique(ref.round(9), axis=0), atol=1e-9)
        cell = np.floor((down - lo + 0.5 * v) / v).astype(np.int64)
        span = cell.max(axis=0) + 1
        keys = (cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2]
        assert np.all(np.diff(keys) > 0)  # sorted by voxel, one centroid each
