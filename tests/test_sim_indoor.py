"""Indoor simulator: rooms, the Kinect-like camera, fused fragments and overlap-selected pairs."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d.sim import generate_pairs, get_preset, list_presets
from bufferx_o3d.sim.fusion import fuse_fragment
from bufferx_o3d.sim.overlap import compute_overlap
from bufferx_o3d.sim.raycast import RayCaster
from bufferx_o3d.sim.scenes import build_room
from bufferx_o3d.sim.sensors import kinect
from bufferx_o3d.sim.trajectories import handheld_trajectory
from bufferx_o3d.transforms import transform_points


@pytest.fixture(scope="module")
def pair(simulated_room_pair):
    return simulated_room_pair  # the conftest's pair: the simulator runs once for every test that needs a room


def test_pair_fields_and_overlap_rule(pair):
    assert pair.source.dtype == np.float64 and pair.source.shape[1] == 3
    assert 20_000 < len(pair.source) < 1_500_000 and 20_000 < len(pair.target) < 1_500_000
    R = pair.T_gt[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert pair.overlap >= 0.3
    assert pair.criteria == {"rte": 0.3, "rre": 15.0, "rmse": 0.2}
    # the stored overlap is what the ground truth gives; a wrong pose gives much less
    assert compute_overlap(pair.source, pair.target, pair.T_gt) == pytest.approx(pair.overlap, abs=1e-4)
    T_bad = pair.T_gt.copy()
    T_bad[:3, 3] += [0.5, 0.0, 0.0]
    assert compute_overlap(pair.source, pair.target, T_bad) < pair.overlap - 0.1


def test_fragment_in_camera_frame(pair):
    # like 3DMatch: the first camera looks along +z, so most of the fragment has positive depth
    assert np.median(pair.source[:, 2]) > 0.5
    assert np.percentile(np.linalg.norm(pair.source, axis=1), 99) < 7.0


def test_kinect_scan_lies_on_mesh_with_range_noise():
    rng = np.random.default_rng(7)
    scene = build_room(rng)
    caster = RayCaster(scene.mesh)
    cam = kinect(160, 120)
    T = handheld_trajectory(scene, 1, rng)[0]
    pts = cam.scan(caster, T, rng)
    assert len(pts) > 3000
    z = pts[:, 2]
    assert z.min() > 0.35 and z.max() < 3.7
    world = transform_points(T, pts)
    d = caster.distance(world)
    sigma = 0.0012 + 0.0019 * (z - 0.4) ** 2
    assert np.median(d / sigma) < 1.5  # |N(0,1)| median 0.67; along-ray noise projects shorter
    assert np.mean(d > 5 * sigma + 0.003) < 0.01


def _small_fragment(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scene = build_room(rng)
    poses = handheld_trajectory(scene, 6, rng)
    return fuse_fragment(RayCaster(scene.mesh), kinect(160, 120), poses, rng)


def test_same_seed_same_bytes():
    a, b, c = _small_fragment(11), _small_fragment(11), _small_fragment(12)
    assert a.tobytes() == b.tobytes()
    assert a.shape != c.shape or a.tobytes() != c.tobytes()


def test_presets_and_bad_input():
    assert "3dmatch-like" in list_presets() and "3dlomatch-like" in list_presets()
    assert get_preset("3dlomatch-like").overlap == (0.1, 0.3)
    with pytest.raises(ValueError, match="unknown simulator preset"):
        get_preset("nope")
    with pytest.raises(ValueError, match="n_pairs"):
        generate_pairs("3dmatch-like", 0)


def test_frames_that_see_nothing_in_range_are_skipped():
    # A camera pressed against a wall (every return nearer than its minimum range) once made the TSDF raise
    # "No block is touched" (generate_pairs('3dmatch-like', 4, seed=1009)); such frames are now left out.
    rng = np.random.default_rng(11)
    scene = build_room(rng)
    poses = handheld_trajectory(scene, 6, rng)
    cam = kinect(160, 120)
    blind = poses[2].copy()
    blind[:3, 3] = blind[:3, 3] + 1e4  # far outside the room: no ray returns
    caster = RayCaster(scene.mesh)
    assert not np.any(cam.depth_image(caster, blind, np.random.default_rng(0)) > 0)
    fused = fuse_fragment(caster, cam, poses[:2] + [blind] + poses[3:], rng)
    assert len(fused) > 1000
