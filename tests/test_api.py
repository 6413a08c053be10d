"""End to end through the public API, with a real checkpoint file of an untrained network.

An untrained network still maps identical local geometry to identical descriptors, so a cloud
registered against a rigidly moved copy of itself checks the whole geometric chain (bootstrapping,
reference axes, yaw, pairwise transforms, consensus, solver) without trained weights. Registration
of real overlapping scans with the bundled weights is tested in the training tests.
"""

import numpy as np
import open3d as o3d
import pytest

import bufferx_o3d
from bufferx_o3d import BufferXConfig, compute_bufferx_feature, registration_bufferx
from bufferx_o3d.config import PatchConfig
from bufferx_o3d.io import to_open3d
from bufferx_o3d.transforms import rotation_error, translation_error

from conftest import apply, rigid

FAST = BufferXConfig(patch=PatchConfig(num_keypoints=1500))  # an untrained network needs the paper's 1500 keypoints


def is_rigid(T):
    T = np.asarray(T)
    return (
        T.shape == (4, 4)
        and np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6)
        and np.isclose(np.linalg.det(T[:3, :3]), 1)
        and np.allclose(T[3], [0, 0, 0, 1])
    )


@pytest.fixture(scope="module")
def moved_copy(room_pair):
    src = room_pair[0]
    T = rigid(np.random.default_rng(3), 1.0)
    return src, apply(T, src), T


def test_one_call_api_recovers_a_rigid_motion_of_the_same_cloud(moved_copy, untrained_weights):
    src, tgt, T = moved_copy
    result = registration_bufferx(to_open3d(src), tgt, config=FAST, weights=untrained_weights)
    assert isinstance(result, o3d.pipelines.registration.RegistrationResult)
    assert is_rigid(result.transformation)
    assert translation_error(result.transformation, T) < 0.05 and rotation_error(result.transformation, T) < 1.0
    assert result.fitness > 0.9 and len(result.correspondence_set) > 0.9 * len(src)


def test_pipeline_reports_stages_and_bootstrapped_parameters(moved_copy, untrained_weights):
    src, tgt, _ = moved_copy
    res = bufferx_o3d.BufferX(FAST, weights=untrained_weights).register(src, tgt)
    assert res.success and res.num_inliers >= 6
    assert set(res.timings) >= {"bootstrapping", "sampling", "descriptor", "matching", "pose", "consensus", "solver"}
    assert 0.001 <= res.voxel_size < 0.1 and res.radii["local"] < res.radii["middle"] < res.radii["global"]
    assert res.scales_used == ("global", "middle", "local")


def test_the_result_carries_the_inlier_search_in_the_callers_frames(moved_copy, untrained_weights):
    src, tgt, T = moved_copy
    off = np.array([100.0, -50.0, 3.0])  # away from the origin, so that a centred frame would show
    res = bufferx_o3d.BufferX(FAST, weights=untrained_weights).register(src + off, tgt)
    search = res.inlier_search
    assert search is not None and search.num_matches == res.num_matches
    assert search.num_inliers >= res.num_inliers and search.scales_used == res.scales_used
    s_in, t_in = search.inliers
    T_off = T.copy()
    T_off[:3, 3] -= T[:3, :3] @ off  # maps src + off onto tgt
    assert np.median(np.linalg.norm(apply(T_off, s_in) - t_in, axis=1)) < search.distance
    # the solver's inliers are consensus inliers
    kept = {tuple(p) for p in np.round(s_in, 9)}
    assert all(tuple(p) in kept for p in np.round(res.source_inliers, 9))


def test_large_offsets_register_like_the_same_pair_at_the_origin(moved_copy, untrained_weights):
    src, tgt, T = moved_copy
    off = np.array([4.5e5, 5.2e6, 35.0])  # UTM-like
    reg = bufferx_o3d.BufferX(FAST, weights=untrained_weights)
    near = reg.register(src, tgt).transformation
    far = reg.register(src + off, tgt + off).transformation
    assert rotation_error(near, T) < 1.0 and rotation_error(far, T) < 1.0  # an offset changes no rotation
    # Errors against the truth, each pose applied in its own frame: both at voxel level
    # (the far cloud's sensor origin is unknown, so its patch axes are flipped toward its centre instead).
    err_near = np.abs(apply(near, src) - tgt).max()
    err_far = np.abs((apply(far, src + off) - off) - tgt).max()
    assert err_near < 0.05 and err_far < 0.05  # both within about two voxels (voxel ~0.02 m)


def test_features_plug_into_stock_open3d_ransac(moved_copy, untrained_weights):
    src, tgt, T = moved_copy
    reg = o3d.pipelines.registration
    kw = dict(config=FAST, weights=untrained_weights, voxel_size=0.02, radius=0.25)
    kp_s, f_s = compute_bufferx_feature(to_open3d(src), **kw)
    kp_t, f_t = compute_bufferx_feature(to_open3d(tgt), viewpoint=T[:3, 3], **kw)
    assert isinstance(f_s, reg.Feature) and f_s.dimension() == 32 and f_s.num() == len(kp_s.points) == 1500
    dist = 0.1
    result = reg.registration_ransac_based_on_feature_matching(
        kp_s,
        kp_t,
        f_s,
        f_t,
        True,
        dist,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(20000, 0.999),
    )
    assert is_rigid(result.transformation)
    assert translation_error(result.transformation, T) < 0.1 and rotation_error(result.transformation, T) < 2.0
    # the drop-in with the same argument order gives the same kind of answer
    same = bufferx_o3d.registration_bufferx_based_on_feature_matching(
        kp_s,
        kp_t,
        f_s,
        f_t,
        True,
        dist,
        reg.TransformationEstimationPointToPoint(False),
        3,
        [],
        reg.RANSACConvergenceCriteria(20000, 0.999),
    )
    assert translation_error(same.transformation, T) < 0.1 and rotation_error(same.transformation, T) < 2.0


def test_drop_in_without_features_runs_the_full_pipeline(moved_copy, untrained_weights):
    src, tgt, T = moved_copy
    reg = o3d.pipelines.registration
    result = bufferx_o3d.registration_bufferx_based_on_feature_matching(
        to_open3d(src),
        to_open3d(tgt),
        None,
        None,
        True,
        0.05,
        criteria=reg.RANSACConvergenceCriteria(5000, 0.999),
        config=FAST,
        weights=untrained_weights,
    )
    assert translation_error(result.transformation, T) < 0.05 and rotation_error(result.transformation, T) < 1.0


def test_same_seed_gives_bit_identical_results(moved_copy, untrained_weights):
    src, tgt, _ = moved_copy
    reg = bufferx_o3d.BufferX(FAST, weights=untrained_weights)
    a, b = reg.register(src, tgt), reg.register(src, tgt)
    assert np.array_equal(a.transformation, b.transformation) and a.num_inliers == b.num_inliers


def _tutorial_global_registration():
    """``execute_global_registration`` of Open3D's tutorial as ``examples/replace_fpfh_ransac.py`` carries it."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "replace_fpfh_ransac.py"
    spec = importlib.util.spec_from_file_location("replace_fpfh_ransac", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.execute_global_registration


def test_open3d_ransac_recipe_registers_street_lidar_with_the_matching_distance():
    """Open3D's RANSAC example with ``preprocess_point_cloud`` returning BUFFER-X features registers a simulated
    street LiDAR pair 10 m apart when given :func:`matching_distance` (the bundled weights, no parameter set)."""
    from bufferx_o3d.sim import generate_pairs, get_preset
    from bufferx_o3d.transforms import rotation_error, translation_error

    pair = generate_pairs("kitti-like", 3, 5300)[2]
    src_down, src_feat = compute_bufferx_feature(to_open3d(pair.source))
    tgt_down, tgt_feat = compute_bufferx_feature(to_open3d(pair.target))
    distance = bufferx_o3d.matching_distance(src_down, tgt_down)
    assert 0.2 < distance < 1.0  # half the spacing of 1,500 keypoints on a street scan, metres
    o3d.utility.random.seed(0)
    # The tutorial's function takes a voxel size and uses 1.5 voxels as its RANSAC distance.
    result = _tutorial_global_registration()(src_down, tgt_down, src_feat, tgt_feat, distance / 1.5)
    criteria = get_preset("kitti-like").criteria
    T = np.asarray(result.transformation)
    assert translation_error(T, pair.T_gt) < criteria["rte"] and rotation_error(T, pair.T_gt) < criteria["rre"]
    with pytest.raises(ValueError, match="coincide"):
        bufferx_o3d.matching_distance(np.zeros((5, 3)), np.zeros((5, 3)))
