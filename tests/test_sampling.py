import numpy as np
import pytest

from bufferx_o3d.sampling import RadiusIndex, farthest_point_sampling, voxel_down


def ball_query(points, queries, radius, num_samples, rng):
    return RadiusIndex(points, radius).ball_query(queries, radius, num_samples, rng)


def coverage(points, keypoints):
    d = np.linalg.norm(points[:, None, :] - keypoints[None, :, :], axis=-1)
    return d.min(axis=1).max()


def test_fps_covers_the_cloud_better_as_n_grows():
    rng = np.random.default_rng(0)
    pts = rng.random((4000, 3)) * [4, 3, 1]
    cov = [coverage(pts, farthest_point_sampling(pts, n, np.random.default_rng(1))) for n in (16, 64, 256)]
    assert cov[0] > cov[1] > cov[2]
    # FPS is far better than random sampling at covering
    rand = pts[rng.choice(len(pts), 64, replace=False)]
    assert cov[1] < coverage(pts, rand)


def test_fps_keypoints_differ_per_call_but_are_seeded():
    pts = np.random.default_rng(0).random((2000, 3))
    a = farthest_point_sampling(pts, 100, np.random.default_rng(5))
    b = farthest_point_sampling(pts, 100, np.random.default_rng(5))
    c = farthest_point_sampling(pts, 100, np.random.default_rng(6))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_ball_query_returns_points_inside_radius_and_random_subsets():
    rng = np.random.default_rng(0)
    pts = rng.random((20000, 3))
    q = pts[:10]
    idx, counts, distinct = ball_query(pts, q, 0.2, 64, np.random.default_rng(1))
    assert idx.shape == (10, 64)
    d = np.linalg.norm(pts[idx] - q[:, None, :], axis=-1)
    assert (d <= 0.2 + 1e-5).all()
    brute = (np.linalg.norm(pts[None] - q[:, None], axis=-1) <= 0.2).sum(1)
    assert np.abs(counts - brute).max() <= 1
    # more than 64 neighbours: a random draw of them, mostly distinct, different per seed
    big = counts >= 128
    assert big.any() and all(len(set(row)) > 48 for row in idx[big])
    idx2, _, _ = ball_query(pts, q, 0.2, 64, np.random.default_rng(2))
    assert not np.array_equal(idx[big], idx2[big])
    # each row: its `distinct` distinct points first, then only repeats of them
    for row, k in zip(idx, distinct):
        assert len(set(row[:k])) == k and set(row[k:]) <= set(row[:k])
    assert (distinct[big] < 64).any() and (distinct[~big] == np.minimum(counts[~big], 64)).all()


def test_ball_query_distinct_first_keeps_the_multiset_of_uniform_draws():
    """Moving the distinct draws of a dense ball first reorders its slots only: the slots are still num_samples
    independent uniform draws over the ball (each point drawn about num_samples / count times)."""
    from bufferx_o3d.sampling import _draw

    rng = np.random.default_rng(3)
    counts = np.array([600, 2000, 5, 0, 64])
    splits = np.concatenate([[0], np.cumsum(counts)])
    idx = np.arange(splits[-1], dtype=np.int32)
    out, distinct = _draw(idx, splits, counts, 64, rng)
    ref = np.random.default_rng(3).random((2, 64)) * counts[:2, None]  # the same draws, unsorted
    for i in range(2):
        assert np.array_equal(np.sort(out[i]), np.sort(splits[i] + ref[i].astype(np.int64)))
        assert distinct[i] == len(np.unique(out[i]))
    assert list(distinct[2:]) == [5, 0, 64] and set(out[2]) == set(range(splits[2], splits[3]))
    # uniformity over many draws: every point of a 600-point ball is drawn, none far more often than chance
    many = np.concatenate([_draw(idx, splits, counts, 64, rng)[0][0] for _ in range(400)])
    hits = np.bincount(many - splits[0], minlength=600)
    assert hits.min() > 10 and hits.max() < 90  # mean 42.7


def test_ball_query_pads_small_patches_by_repeating_neighbours():
    pts = np.array([[0, 0, 0], [0.01, 0, 0], [5, 5, 5]], float)
    idx, counts, distinct = ball_query(pts, pts[:1], 0.1, 8, np.random.default_rng(0))
    assert counts[0] == 2 and distinct[0] == 2 and set(idx[0]) == {0, 1}


def test_voxel_down_keeps_large_offsets_exact():
    rng = np.random.default_rng(0)
    pts = rng.random((3000, 3)) * 10
    off = np.array([4.5e6, 5.3e6, 120.0])
    a = voxel_down(pts, 0.5)
    b = voxel_down(pts + off, 0.5) - off
    assert len(a) == len(b)
    assert np.abs(np.sort(a, axis=0) - np.sort(b, axis=0)).max() < 1e-6


def test_radius_index_built_once_serves_every_smaller_radius_exactly():
    rng = np.random.default_rng(3)
    pts = rng.random((5000, 3)) * [4.0, 3.0, 1.0]
    q = pts[rng.choice(len(pts), 50, replace=False)]
    index = RadiusIndex(pts, 0.6)
    for r in (0.05, 0.2, 0.6):
        _, counts, _ = index.ball_query(q, r, 32, np.random.default_rng(0))
        truth = (np.linalg.norm(pts[None] - q[:, None], axis=-1) <= r).sum(1)
        assert np.abs(counts - truth).max() <= 1  # float32 rounding at the sphere's surface
        assert np.array_equal(counts, ball_query(pts, q, r, 32, np.random.default_rng(0))[1])
    with pytest.raises(ValueError, match="radius must be in"):
        index.ball_query(q, 0.7, 32, np.random.default_rng(0))


def test_neighbourhood_eigenvalues_match_lapack_on_lines_planes_and_blobs():
    from bufferx_o3d.sampling import nearest_neighbours, neighbourhood_eigenvalues

    rng = np.random.default_rng(3)
    t = rng.random(300)
    line = np.stack([t, 0.001 * rng.random(300), 0.001 * rng.random(300)], 1)
    plane = np.stack([rng.random(300), rng.random(300), 1e-4 * rng.random(300)], 1) + 5.0
    blob = rng.normal(size=(300, 3)) - 5.0
    points = np.vstack([line, plane, blob])
    vals = neighbourhood_eigenvalues(points, 16)
    nb, _ = nearest_neighbours(points, points, 16)
    hood = points[nb] - points[nb].mean(axis=1, keepdims=True)
    ref = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", hood, hood) / 16)
    assert vals.shape == (900, 3)
    assert np.all(np.diff(vals, axis=1) >= -1e-12)  # ascending
    assert np.allclose(vals, ref, rtol=1e-6, atol=1e-9 * ref[:, 2:].max())


@pytest.mark.parametrize("dense", [True, False])
def test_shift_histogram_counts_every_long_difference_once(dense, monkeypatch):
    import bufferx_o3d.ambiguity as ambiguity

    rng = np.random.default_rng(4)
    src, tgt = rng.random((120, 3)) * 10, rng.random((90, 3)) * 10 + 3
    if not dense:  # the sorted path, taken where the dense grid of every possible difference would be too large
        monkeypatch.setattr(ambiguity, "DENSE_HISTOGRAM_CELLS", 0)
    cells, counts = ambiguity.shift_histogram(src, tgt, 0.7, 2.0, chunk=1000)
    diff = (tgt[None] - src[:, None]).reshape(-1, 3)
    diff = diff[np.linalg.norm(diff, axis=1) > 2.0]
    ref_cells, ref_counts = np.unique(np.floor(diff / 0.7).astype(np.int64), axis=0, return_counts=True)
    assert counts.sum() == len(diff)
    assert np.all(np.diff(counts) <= 0)  # most votes first
    assert dict(zip(map(tuple, cells), counts)) == dict(zip(map(tuple, ref_cells), ref_counts))
    order = np.lexsort(ref_cells.T[::-1])  # ties in lexicographic cell order, as np.unique sorts keys
    top = ref_cells[order][np.argsort(-ref_counts[order], kind="stable")]
    assert np.array_equal(cells, top)


def test_voxel_down_in_voxel_order_gives_open3ds_voxels_in_a_sixth_of_the_memory():
    import tracemalloc

    rng = np.random.default_rng(4)
    for scale, offset in ((1.0, 0.0), (50.0, 1e3), (10.0, 4.5e6)):
        pts = rng.normal(0, scale, (200_000, 3)) + offset
        a, b = voxel_down(pts, scale / 20), voxel_down(pts, scale / 20, voxel_order=True)
        assert len(a) == len(b)
        q = np.floor((b - pts.min(axis=0) + scale / 40) / (scale / 20)).astype(np.int64)  # Open3D's voxel of each
        assert np.all(np.diff(q[:, 0]) >= 0) and not np.all(np.diff(a[:, 0]) >= 0)  # voxel order, not Open3D's
        a, b = a[np.lexsort(a.T)], b[np.lexsort(b.T)]
        assert np.abs(a - b).max() < 1e-9 * max(offset, scale)  # the same centroids, to the sums' last bits
    # sorted by voxel: numpy's arrays only, traced, ~39 bytes a point beside the output (Open3D's hash map: ~240)
    pts = rng.uniform(0, 100, (1_000_000, 3))
    tracemalloc.start()
    down = voxel_down(pts, 0.5, voxel_order=True)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert (peak - down.nbytes) / len(pts) < 80
    # a grid too fine for 64-bit keys takes Open3D's path, with the same answer
    wide = np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6], [1e6, 1e6, 1e6 + 1e-4]])
    assert len(voxel_down(wide, 1e-3, voxel_order=True)) == len(voxel_down(wide, 1e-3)) == 2


def test_extent_is_numpys_axis_minimum_and_maximum():
    from bufferx_o3d.sampling import extent

    pts = np.random.default_rng(6).normal(0, 50, (10_000, 3)) + [4.5e6, 0.0, -3.0]
    lo, hi = extent(pts)
    assert np.array_equal(lo, pts.min(axis=0)) and np.array_equal(hi, pts.max(axis=0))
    assert extent(pts.astype(np.float32))[0].dtype == np.float32
    with pytest.raises(ValueError, match="non-empty"):
        extent(np.zeros((0, 3)))


def test_closed_form_eigenvalues_and_eigenvectors_match_lapack():
    """symmetric_eigenvalues / eigenvectors_of against numpy's eigh on the scatter matrices of planar, linear,
    isotropic and random neighbourhoods: the same eigenvalues, and the smallest one's eigenvector the same up to sign
    where it is unique (any unit vector of the eigenspace where it is not)."""
    from bufferx_o3d.sampling import eigenvectors_of, symmetric_eigenvalues

    rng = np.random.default_rng(3)
    shapes = {"planar": (1.0, 0.6, 0.01), "linear": (1.0, 0.01, 0.01), "isotropic": (1.0, 1.0, 1.0), "random": None}
    for name, axes in shapes.items():
        spread = rng.uniform(0.1, 2.0, size=(500, 1, 3)) if axes is None else np.array(axes)
        hood = rng.normal(size=(500, 16, 3)) * spread
        hood = hood @ np.linalg.qr(rng.normal(size=(500, 3, 3)))[0]
        hood -= hood.mean(axis=1, keepdims=True)
        C = hood.transpose(0, 2, 1) @ hood
        w, v = np.linalg.eigh(C)
        ours = symmetric_eigenvalues(C)
        np.testing.assert_allclose(ours, w, atol=1e-9 * float(np.abs(w).max()), err_msg=name)
        n = eigenvectors_of(C, ours[:, 0])
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12, err_msg=name)
        residual = np.linalg.norm(np.einsum("nij,nj->ni", C, n) - ours[:, :1] * n, axis=1)
        assert residual.max() < 1e-8 * float(np.abs(w).max()), name
        unique = (w[:, 1] - w[:, 0]) > 1e-3 * w[:, 2]
        if name in ("planar", "random"):
            assert unique.mean() > 0.9, name
            assert np.abs(np.einsum("ni,ni->n", n[unique], v[unique, :, 0])).min() > 1 - 1e-9, name
    assert np.allclose(eigenvectors_of(np.tile(np.eye(3), (2, 1, 1)), np.ones(2)), [0.0, 0.0, 1.0])
