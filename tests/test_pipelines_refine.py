"""Refinement (KISS-ICP, Open3D ICP / GICP, small_gicp) and the FPFH + RANSAC baseline on real components."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d.io import read_point_cloud
from bufferx_o3d.metrics import registration_error
from bufferx_o3d.pipelines.baseline import registration_fpfh_ransac
from bufferx_o3d.pipelines.refine import PipelineRefinementConfig, refine_registration, small_gicp_available
from bufferx_o3d.pipelines.scale import RegistrationScale, compute_registration_scale, scale_from_bootstrap
from bufferx_o3d.transforms import as_transform, perturb

from conftest import shared_data


def _perturb(T: np.ndarray, translation: float, degrees: float, seed: int = 0) -> np.ndarray:
    return perturb(T, translation, degrees, np.random.default_rng(seed))


@pytest.fixture(scope="module")
def room_scale(room_pair) -> RegistrationScale:
    source, target, _ = room_pair
    return compute_registration_scale(source, target)


METHODS = [
    "gicp",
    "point_to_plane",
    "kiss_icp",
    "point_to_point",
    pytest.param("small_gicp", marks=pytest.mark.skipif(not small_gicp_available(), reason="small_gicp not installed")),
]


@pytest.mark.parametrize("method", METHODS)
def test_refinement_moves_a_perturbed_pose_towards_ground_truth(room_pair, room_scale, method: str) -> None:
    source, target, T_gt = room_pair
    init = _perturb(T_gt, 0.06, 3.0)
    before = registration_error(init, T_gt)
    ref = refine_registration(source, target, init, PipelineRefinementConfig(method=method), scale=room_scale)
    after = registration_error(ref.transformation, T_gt)
    assert after.rre < 0.5 * before.rre and after.rte < before.rte
    if method in ("gicp", "point_to_plane", "small_gicp"):  # the plane-aware ones reach ~cm on rooms
        assert after.rte < 0.03 and after.rre < 0.5
    # Honest scoring: the same evaluation as Open3D's on the voxelized clouds at the fine distance.
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source)).voxel_down_sample(room_scale.voxel_size)
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(target)).voxel_down_sample(room_scale.voxel_size)
    check = o3d.pipelines.registration.evaluate_registration(src, tgt, room_scale.fine_distance, ref.transformation)
    assert ref.result.fitness == pytest.approx(check.fitness)
    assert ref.result.inlier_rmse == pytest.approx(check.inlier_rmse)
    assert len(ref.result.correspondence_set) == len(check.correspondence_set) > 100
    wrong = o3d.pipelines.registration.evaluate_registration(src, tgt, room_scale.fine_distance, init)
    assert ref.result.fitness > wrong.fitness
    # Information matrix: symmetric positive definite, rotation block first.
    info = ref.information
    assert info.shape == (6, 6) and np.allclose(info, info.T)
    assert np.linalg.eigvalsh(info).min() > 0
    assert info[3, 3] == pytest.approx(len(check.correspondence_set))


def test_fpfh_ransac_then_refinement_on_real_rgbd_fragments() -> None:
    folder = shared_data("3dmatch_pair")
    source = read_point_cloud(folder / "source.ply")
    target = read_point_cloud(folder / "target.ply")
    T_gt = np.loadtxt(folder / "gt.txt")
    scale = compute_registration_scale(source, target)
    coarse = registration_fpfh_ransac(source, target, scale=scale)
    before = registration_error(coarse.transformation, T_gt)
    assert before.within(0.3, 15.0), f"FPFH + RANSAC failed on the real pair: {before}"
    ref = refine_registration(source, target, coarse.transformation, scale=scale)
    # The demo's ground truth is itself ~0.1 m / 1.3 deg from the ICP optimum (which fits better).
    after = registration_error(ref.transformation, T_gt)
    assert after.rte < 0.15 and after.rre < 2.0
    at_gt = refine_registration(source, target, T_gt, PipelineRefinementConfig(stages=1), scale=scale)
    assert ref.result.fitness >= at_gt.result.fitness - 0.01


def test_scale_comes_from_bootstrapping(room_pair) -> None:
    source, target, _ = room_pair
    sc = compute_registration_scale(source, target)
    # Indoor RGB-D rooms: a few-centimetre voxel, the local radius a few voxels.
    assert 0.01 < sc.voxel_size < 0.06
    assert sc.coarse_distance > sc.fine_distance == pytest.approx(1.5 * sc.voxel_size)
    d = sc.distances(3)
    assert d[0] == pytest.approx(sc.coarse_distance) and d[-1] == pytest.approx(sc.fine_distance)
    assert d[0] > d[1] > d[2]
    with pytest.raises(ValueError, match="local"):
        scale_from_bootstrap(0.05, {"global": 1.0})
    with pytest.raises(ValueError, match="positive"):
        scale_from_bootstrap(0.0, {"local": 1.0})


def test_kiss_icp_refines_real_lidar_scans() -> None:
    folder = shared_data("kitti00_seq")
    source = read_point_cloud(folder / "scan_000001.ply")
    target = read_point_cloud(folder / "scan_000000.ply")
    sc = compute_registration_scale(source, target)
    assert 0.2 < sc.voxel_size < 1.0  # LiDAR: the local radius, not the ~2 cm sphericity voxel, sets it
    ref = refine_registration(source, target, np.eye(4), PipelineRefinementConfig(method="kiss_icp"), scale=sc)
    # The car moved ~0.7 m forward (ICP's figure; the shipped poses say 0.86 m, trusted to tens of cm).
    assert 0.5 < ref.transformation[0, 3] < 0.95 and abs(ref.transformation[1, 3]) < 0.2
    assert ref.result.fitness > 0.8


def test_bad_input_is_rejected(room_pair, room_scale) -> None:
    source, target, _ = room_pair
    with pytest.raises(ValueError, match="4x4"):
        refine_registration(source, target, np.eye(3), scale=room_scale)
    with pytest.raises(ValueError, match="not a rotation"):
        refine_registration(source, target, np.diag([1.0, 1.0, -1.0, 1.0]), scale=room_scale)
    with pytest.raises(ValueError, match="NaN"):
        refine_registration(source, target, np.full((4, 4), np.nan), scale=room_scale)
    with pytest.raises(ValueError, match="source"):
        refine_registration(np.zeros((0, 3)), target, np.eye(4), scale=room_scale)
    with pytest.raises(ValueError):
        PipelineRefinementConfig(method="ndt")
    # Rotations that drifted slightly from orthonormal (chained products) are projected, not rejected.
    T = np.eye(4)
    T[:3, :3] += 1e-7
    np.testing.assert_allclose(as_transform(T)[:3, :3] @ as_transform(T)[:3, :3].T, np.eye(3), atol=1e-12)
