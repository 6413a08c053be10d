"""Place recognition on simulated LiDAR drives: Scan Context and BUFFER-X place descriptors, their yaw
invariance, the on-disk cache and top-k retrieval."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d.pipelines.place_recognition import (
    BufferXPlaceConfig,
    BufferXPlaceDescriptor,
    ScanContext,
    describe_scans,
    retrieve,
)
from bufferx_o3d.transforms import transform_points


def yaw(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


@pytest.fixture(scope="module")
def drive():
    from bufferx_o3d.pipelines.simulation import simulate_drives

    # Tuning seed 3: a VLP-16 drive, scans 1 m apart; scan 0 and scan 15 are 15 m apart.
    return simulate_drives("kitti-like", [("vlp16", 0, 0, 16)], seed=3)[0]


def test_scan_context_is_yaw_invariant_and_finds_the_shift(drive) -> None:
    sc = ScanContext()
    a = sc.describe(drive.scans[0])
    assert a.shape == (20, 60) and a.max() > 0
    turned = sc.describe(transform_points(yaw(42.0), drive.scans[0]))  # 7 sectors of 6 deg
    np.testing.assert_allclose(sc.ring_key(turned), sc.ring_key(a), atol=0.15)
    d, shift = sc.shift_distance(turned, np.stack([a, sc.describe(drive.scans[15])]))
    assert d[0] < 0.1 < d[1], d
    assert shift[0] in (59 - 7 + 1, 60 - 7 - 1, 60 - 7, 60 - 7 + 1)  # the grid moved 7 sectors (+-1 for binning)


def test_bufferx_place_descriptor_is_yaw_invariant(drive) -> None:
    # The default keypoint count: with 96 keypoints the draw of keypoints alone moved the descriptor of the street
    # scans (crowned, uneven roads) about as far as 15 m of driving (0.060 vs 0.049); with 256 it is 0.0013 vs 0.025.
    describer = BufferXPlaceDescriptor(BufferXPlaceConfig())
    here = describer.describe(drive.scans[0])
    turned = describer.describe(transform_points(yaw(137.0), drive.scans[0]))  # 6.1 sectors of 22.5 deg
    far = describer.describe(drive.scans[15])
    assert here.shape == turned.shape == (16 * 16 * 32,)  # rings x sectors x patch descriptor
    d = describer.distances(turned[None], np.stack([here, far]))[0]
    assert d[0] < 0.5 * d[1], d
    # The order-free pooling (no sectors) is a unit vector, and a turned scan stays nearer than most places 10 m
    # and more away. It cannot tell this street's look-alike scans apart (scan 15, 15 m on, lies nearer than the
    # turned scan, 0.0026 against 0.0037; with Open3D's voxel order, whose random draws differed, 0.0038 against
    # 0.0035): the voxel grid does not turn with the scan, and without sectors the re-drawn keypoints weigh
    # as much as 15 m of street (recall@1 0.31 in docs/multi-session-mapping.md, against 0.94 with sectors).
    flat = BufferXPlaceDescriptor(BufferXPlaceConfig(sectors=0, rings=8, ring_width=4.0))
    here = flat.describe(drive.scans[0])
    assert abs(np.linalg.norm(here) - 1) < 1e-9
    turned = flat.describe(transform_points(yaw(137.0), drive.scans[0]))
    away = np.stack([flat.describe(s) for s in drive.scans[10:]])  # 10-15 m on
    d_turned, d_away = flat.distances(turned[None], here[None])[0, 0], flat.distances(turned[None], away)[0]
    assert d_turned < 0.5 * np.median(d_away), (d_turned, d_away)
    # A shared radius: the reference scan's bootstrapped middle-scale radius, then kept.
    fixed = describer.for_reference(drive.scans[0])
    assert fixed.config.radius is not None and 0.5 < fixed.config.radius < 10
    assert fixed.for_reference(drive.scans[15]) is fixed


def test_session_normalize_removes_the_common_part() -> None:
    describer = BufferXPlaceDescriptor(BufferXPlaceConfig(sectors=0))
    rng = np.random.default_rng(0)
    common = rng.normal(size=16) * 10
    d = common + rng.normal(size=(30, 16))
    out = describer.session_normalize(d)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0)
    assert abs(out.mean(axis=0) @ common) < 0.1 * np.linalg.norm(common)


def test_grid_descriptors_lose_the_sessions_ring_profile_and_match_at_the_best_sector_shift() -> None:
    describer = BufferXPlaceDescriptor(BufferXPlaceConfig(rings=3, sectors=4))
    rng = np.random.default_rng(1)
    profile = rng.normal(size=(1, 3, 1, 5)) * 10  # one mean descriptor per ring, shared by the session's scans
    grids = profile + rng.normal(size=(20, 3, 4, 5))
    out = describer.session_normalize(grids.reshape(20, -1)).reshape(20, 3, 4, 5)
    np.testing.assert_allclose(out.mean(axis=(0, 2)), 0.0, atol=1e-9)
    # a scan seen turned by one sector is found at distance 0 among the others
    turned = np.roll(out[7], 1, axis=1).reshape(1, -1)
    d = describer.distances(turned, out.reshape(20, -1))[0]
    assert int(np.argmin(d)) == 7 and d[7] < 1e-9 < d.min(initial=np.inf, where=np.arange(20) != 7)


class CountingScanContext(ScanContext):
    calls = 0

    def describe(self, points):
        CountingScanContext.calls += 1
        return super().describe(points)


def test_descriptors_are_cached_with_the_scan(tmp_path, drive) -> None:
    describer = CountingScanContext()
    first = describe_scans(describer, drive.scans[:4], tmp_path)
    assert CountingScanContext.calls == 4 and len(list(tmp_path.glob("*.npy"))) == 4
    again = describe_scans(describer, drive.scans[:4], tmp_path)
    assert CountingScanContext.calls == 4  # read back, not recomputed
    np.testing.assert_array_equal(first, again)
    (next(tmp_path.glob("*.npy"))).write_bytes(b"broken")  # a partly written entry is recomputed
    describe_scans(describer, drive.scans[:4], tmp_path)
    assert CountingScanContext.calls == 5


def test_retrieve_returns_the_nearest_first(drive) -> None:
    sc = ScanContext()
    db = describe_scans(sc, drive.scans[::3])  # scans 0, 3, ..., 15
    idx, dist = retrieve(sc, describe_scans(sc, [drive.scans[6], drive.scans[13]]), db, 3)
    assert idx.shape == dist.shape == (2, 3)
    assert idx[0, 0] == 2 and idx[1, 0] in (4, 5)  # scan 6 itself; scan 13 next to 12 or 15
    assert np.all(np.diff(dist, axis=1) >= 0)
    idx, _ = retrieve(sc, db[:1], db[:2], 10)
    assert idx.shape == (1, 2)
    with pytest.raises(ValueError, match="k must be"):
        retrieve(sc, db[:1], db, 0)
