"""Voxel downsampling, farthest point sampling, nearest neighbours and ball query (Open3D / numpy, no compiled
extension)."""

from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np
import open3d as o3d

from .io import to_open3d


def extent(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The per-axis minimum and maximum of ``(N, D)`` points, a column at a time: numpy reduces a C-ordered
    ``(N, 3)`` array along axis 0 about 7x slower than each of its columns alone (2M points: 67 ms against 10 ms),
    with the same values."""
    points = np.asarray(points)
    if points.ndim != 2 or len(points) == 0:
        raise ValueError(f"extent: expected a non-empty (N, D) array, got shape {points.shape}")
    lo = np.array([points[:, c].min() for c in range(points.shape[1])])
    hi = np.array([points[:, c].max() for c in range(points.shape[1])])
    return lo, hi


def voxel_down(points: np.ndarray, voxel_size: float, overwrite: bool = False, voxel_order: bool = False) -> np.ndarray:
    """Centroid-per-voxel downsampling (Open3D's ``voxel_down_sample``), the paper's f_v.

    ``overwrite``: ``points`` (a float64 array nobody else reads, e.g. a fresh concatenation passed straight in) is
    the scratch space for its shift to the minimum corner, and is let go before Open3D downsamples: one copy of
    the points alive then instead of three (a map of millions of points).

    ``voxel_order``: the same voxels and centroids (to the last bits of their sums), computed in numpy from the
    points sorted by voxel and returned in that order, not in Open3D's hash order: about 40 bytes a point beside
    the points instead of Open3D's ~240, and ~5x faster (a map of millions of points; 1.6M points: 81 MB and
    0.56 s against 381 MB and 3.1 s). The registration uses it too: its samplers draw from the points in this
    order, which does not depend on Open3D's hash map (a 120k-point LiDAR scan at a 2 cm voxel: 8 ms against
    36 ms, and the stages after it run faster on points stored in voxel order)."""
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    # Voxelize relative to the minimum corner, in float64, so huge offsets do not alias voxels.
    lo, hi = extent(points)
    if voxel_order:
        down = _voxel_centroids(points, lo, hi, voxel_size)
        if down is not None:
            return down
    own = overwrite and points.dtype == np.float64 and points.flags.c_contiguous and points.flags.writeable
    shifted = np.subtract(points, lo, out=points) if own else points - lo
    del points
    cloud = to_open3d(shifted)
    del shifted
    down = cloud.voxel_down_sample(voxel_size)
    del cloud
    return np.asarray(down.points) + lo


def _voxel_centroids(points: np.ndarray, lo: np.ndarray, hi: np.ndarray, voxel_size: float) -> "np.ndarray | None":
    """:func:`voxel_down`'s ``voxel_order`` path: Open3D's voxel of each point (``floor((p - lo + v/2) / v)``, its
    grid about the minimum corner ``lo``; ``hi``: the points' maximum), one int64 key a point, a stable sort by
    key and the per-voxel sums in that order; ``None`` where the grid's keys would not fit 64 bits (Open3D's path then)."""
    half = 0.5 * voxel_size
    span = np.floor((hi - lo + half) / voxel_size).astype(np.int64) + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0**62:
        return None
    keys = np.zeros(len(points), dtype=np.int64)
    for c in range(3):  # one axis at a time: one int64 a point at once
        keys *= span[c]
        keys += np.floor((points[:, c] - lo[c] + half) / voxel_size).astype(np.int64)
    order = np.argsort(keys, kind="stable")
    keys = keys[order]
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    del keys
    counts = np.diff(np.r_[starts, len(order)])
    down = np.empty((len(starts), 3))
    for c in range(3):
        down[:, c] = np.add.reduceat(points[order, c] - lo[c], starts) / counts + lo[c]
    return down


def nearest_neighbours(
    points: np.ndarray, queries: np.ndarray, k: int = 1, squared: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest ``points`` of each query (Open3D's k-NN index, float32 coordinates): indices ``(Q, k)``
    int64 and Euclidean distances ``(Q, k)`` float64, nearest first (``squared``: Open3D's float32 squared
    distances as they come, for comparisons against a squared radius)."""
    tree = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.asarray(points, dtype=np.float32)))
    tree.knn_index()
    idx, d2 = tree.knn_search(o3d.core.Tensor(np.asarray(queries, dtype=np.float32)), k)
    d2 = d2.numpy()
    return idx.numpy().astype(np.int64), d2 if squared else np.sqrt(d2.astype(np.float64))


def neighbourhood_eigenvalues(points: np.ndarray, k: int) -> np.ndarray:
    """Eigenvalues ``(N, 3)``, ascending, of each point's ``k``-nearest-neighbour covariance (the point itself
    included): Open3D's ``estimate_point_covariances`` (exact k-NN in float64, in C++), then the closed-form
    eigenvalues of a symmetric 3x3 matrix (Smith's trigonometric method), instead of a batched LAPACK call per point."""
    C = np.asarray(
        o3d.geometry.PointCloud.estimate_point_covariances(to_open3d(points), o3d.geometry.KDTreeSearchParamKNN(k))
    )
    return symmetric_eigenvalues(C)


def symmetric_eigenvalues(C: np.ndarray) -> np.ndarray:
    """Eigenvalues ``(N, 3)``, ascending, of symmetric ``(N, 3, 3)`` matrices in closed form (Smith's trigonometric
    method), about 10x faster than ``np.linalg.eigh`` on many small matrices."""
    a, b, c = C[:, 0, 0], C[:, 1, 1], C[:, 2, 2]
    d, e, f = C[:, 0, 1], C[:, 1, 2], C[:, 0, 2]
    q = (a + b + c) / 3.0
    p = np.sqrt(((a - q) ** 2 + (b - q) ** 2 + (c - q) ** 2 + 2.0 * (d * d + e * e + f * f)) / 6.0)
    s = np.where(p > 0, p, 1.0)
    A, B, D = (a - q) / s, (b - q) / s, (c - q) / s  # (C - q I) / p: its determinant / 2 is cos(3 phi)
    E, F, G = d / s, e / s, f / s
    r = np.clip((A * (B * D - F * F) - E * (E * D - F * G) + G * (E * F - B * G)) / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    largest = q + 2.0 * p * np.cos(phi)
    smallest = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return np.stack([smallest, 3.0 * q - largest - smallest, largest], axis=1)


def eigenvectors_of(C: np.ndarray, eigenvalues: np.ndarray) -> np.ndarray:
    """Unit eigenvectors ``(N, 3)`` of symmetric ``(N, 3, 3)`` matrices for one eigenvalue each: the longest cross
    product of two rows of ``C - eigenvalue I`` (those rows span the plane orthogonal to the eigenvector). Where the
    eigenvalue is repeated the eigenvector is not unique and any unit vector of its eigenspace may come back; the
    sign is arbitrary, as LAPACK's."""
    A = C - eigenvalues[:, None, None] * np.eye(3)
    r0, r1, r2 = A[:, 0], A[:, 1], A[:, 2]
    cands = np.stack([np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)], axis=1)  # (N, 3 candidates, 3)
    norms = np.einsum("nci,nci->nc", cands, cands)
    best = np.argmax(norms, axis=1)
    v = cands[np.arange(len(C)), best]
    length = np.sqrt(norms[np.arange(len(C)), best])
    out = np.zeros_like(v)
    ok = length > 0
    out[ok] = v[ok] / length[ok, None]
    out[~ok] = (0.0, 0.0, 1.0)  # C = eigenvalue I: every vector is an eigenvector
    return out


def keypoint_spacing(keypoints: np.ndarray) -> float:
    """Median distance from a keypoint to its nearest other keypoint (FPS spacing)."""
    if len(keypoints) < 2:
        return 0.0
    d2 = nearest_neighbours(keypoints, keypoints, 2, squared=True)[1]
    return float(np.median(np.sqrt(d2[:, 1])))


def random_subset(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``n`` points drawn without replacement (all of them, in order, when fewer)."""
    if len(points) <= n:
        return points
    return points[np.sort(rng.choice(len(points), n, replace=False))]


def farthest_point_sampling(
    points: np.ndarray, n: int, rng: np.random.Generator, candidates_per_point: int = 0, compute: bool = True
) -> Optional[np.ndarray]:
    """``n`` keypoints by farthest point sampling from a random start point.

    A random start per call gives independent keypoints per scale, as the paper asks (Sec. 4.2).
    FPS costs O(N n); with ``candidates_per_point > 0`` it runs on a random subset of at most
    ``candidates_per_point * n`` points, which covers the cloud as evenly (the farthest point of a dense
    random subset is within its spacing of the farthest point of the cloud) at a fraction of the cost.
    Returns all points when the cloud has ``n`` or fewer. ``compute=False`` makes the same random draws and
    returns ``None`` without sampling: a caller that skips a sample keeps ``rng`` where the sample would have left it.
    """
    if len(points) <= n:
        return points.copy() if compute else None
    if candidates_per_point > 0:
        points = random_subset(points, max(n + 1, candidates_per_point * n), rng)
    start = int(rng.integers(len(points)))
    if not compute:
        return None
    sampled = to_open3d(points).farthest_point_down_sample(n, start_index=start)
    return np.asarray(sampled.points)


class FarthestPointSampler:
    """Farthest point sampling that resumes: :meth:`take` returns the first ``n`` picks in the order they were made,
    so that every prefix is a farthest point sample of its own size and a larger ``n`` costs only the new picks.

    Candidates and start as :func:`farthest_point_sampling` for ``max_keypoints`` (a random subset of at most
    ``candidates_per_point * max_keypoints`` points, a random start); the same picks as Open3D's FPS on them up to
    near-ties (distances in float32). One pick costs one pass over the candidates: a vector-matrix product on their
    centred coordinates, stored (3, N).
    """

    def __init__(self, points: np.ndarray, max_keypoints: int, rng: np.random.Generator, candidates_per_point: int = 0):
        if candidates_per_point > 0 and len(points) > max_keypoints:
            points = random_subset(points, max(max_keypoints + 1, candidates_per_point * max_keypoints), rng)
        self.points = points
        centred = (np.asarray(points, dtype=np.float64) - np.mean(points, axis=0)).astype(np.float32)
        self._norms = np.einsum("ij,ij->i", centred, centred)
        self._coords = np.ascontiguousarray(centred.T)  # (3, N): the product below reads it row by row
        start = int(rng.integers(len(points))) if len(points) > max_keypoints else 0
        self._picks = [start]
        self._dist = self._squared_distances(start)

    def _squared_distances(self, i: int) -> np.ndarray:
        d = (-2.0 * self._coords[:, i]) @ self._coords
        d += self._norms
        d += self._norms[i]
        return d

    def take(self, n: int) -> np.ndarray:
        """The first ``n`` keypoints; every candidate, the picks first, when there are at most ``n``."""
        if n >= len(self.points):
            rest = np.setdiff1d(np.arange(len(self.points)), self._picks)
            return self.points[np.concatenate((np.asarray(self._picks), rest))]
        while len(self._picks) < n:
            i = int(self._dist.argmax())
            self._picks.append(i)
            np.minimum(self._dist, self._squared_distances(i), out=self._dist)
        return self.points[np.asarray(self._picks[:n])]


class BallQuery(NamedTuple):
    """The result of :meth:`RadiusIndex.ball_query`."""

    indices: np.ndarray
    """(Q, num_samples) point indices; each row's first ``distinct`` slots are distinct points, the rest repeat them"""
    counts: np.ndarray
    """(Q,) points within the radius (0: an empty ball)"""
    distinct: np.ndarray
    """(Q,) distinct points among a row's slots: ``counts`` for balls of at most num_samples points, fewer for larger
    balls, whose num_samples random draws repeat some points"""


class RadiusIndex:
    """Open3D's fixed-radius hash index of one cloud, built once for the largest radius and searched at any radius
    up to it (the three scales of a cloud share it)."""

    def __init__(self, points: np.ndarray, max_radius: float):
        if max_radius <= 0:
            raise ValueError(f"radius must be positive, got {max_radius}")
        self.max_radius = float(max_radius)
        self.centre = points.mean(axis=0)
        self._tree = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor((points - self.centre).astype(np.float32)))
        self._tree.fixed_radius_index(self.max_radius)

    def ball_query(
        self,
        queries: np.ndarray,
        radius: float,
        num_samples: int,
        rng: np.random.Generator,
        max_neighbours: int = 4_000_000,
    ) -> BallQuery:
        """For each query, ``num_samples`` indices of points within ``radius``, drawn at random.

        Patches with more neighbours take ``num_samples`` uniform random draws (with replacement); patches with
        fewer take all their neighbours and repeat them. Either way a row's distinct points come first (see
        :class:`BallQuery`), so that order-invariant consumers can skip the repeats.
        """
        if not 0 < radius <= self.max_radius:
            raise ValueError(f"radius must be in (0, {self.max_radius:g}] for this index, got {radius}")
        q32 = (queries - self.centre).astype(np.float32)
        out = np.zeros((len(queries), num_samples), dtype=np.int64)
        counts = np.zeros(len(queries), dtype=np.int64)
        distinct = np.zeros(len(queries), dtype=np.int64)
        # Dense clouds can hold tens of thousands of points per ball: search in chunks of queries
        # sized (from the first, small chunk) so that a chunk's neighbour list stays near max_neighbours.
        chunk = min(64, len(queries))
        start = 0
        while start < len(queries):
            stop = min(start + chunk, len(queries))
            idx, _, splits = self._tree.fixed_radius_search(o3d.core.Tensor(q32[start:stop]), float(radius), sort=False)
            idx, splits = idx.numpy(), splits.numpy().astype(np.int64)  # idx stays int32: only drawn entries widen
            c = np.diff(splits)
            counts[start:stop] = c
            if idx.size:
                out[start:stop], distinct[start:stop] = _draw(idx, splits, c, num_samples, rng)
            chunk = max(1, int(max_neighbours / max(idx.size / (stop - start), 1.0)))
            start = stop
        return BallQuery(out, counts, distinct)


def _draw(
    idx: np.ndarray, splits: np.ndarray, counts: np.ndarray, num_samples: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Balls with at most num_samples neighbours take all of them, repeated cyclically (the
    networks are invariant to order and repeats); larger balls take num_samples uniform random draws,
    with their distinct draws moved first (the multiset, which the reference axis weighs, is unchanged).
    Two sorts of num_samples values per ball, never a sort over all neighbours.
    Returns ``(indices, distinct counts)``."""
    pos = np.arange(num_samples)[None, :] % np.maximum(counts, 1)[:, None]
    distinct = np.minimum(counts, num_samples)
    big = counts > num_samples
    if big.any():  # random draws only for the balls that need them
        draws = np.sort((rng.random((int(big.sum()), num_samples)) * counts[big, None]).astype(np.int32), axis=1)
        repeat = np.zeros(draws.shape, dtype=bool)
        repeat[:, 1:] = draws[:, 1:] == draws[:, :-1]
        # A second sort with the repeats flagged in bit 30 (positions in a ball are < 2^30) moves them after the
        # first occurrences, each group still sorted: a stable partition of the row.
        pos[big] = np.sort(draws | (repeat.astype(np.int32) << 30), axis=1) & ((1 << 30) - 1)
        distinct[big] = num_samples - repeat.sum(axis=1)
    out = idx[np.minimum(splits[:-1, None] + pos, idx.size - 1)].astype(np.int64)
    out[counts == 0] = 0
    return out, distinct
