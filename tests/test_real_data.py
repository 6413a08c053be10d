"""The bundled weights on real scans never trained on: the 3DMatch pair and KITTI scans of ``../shared/data``.

The bounds are a few times the errors measured when they were set (docs/model-card.md), well inside the datasets'
success criteria (3DMatch: 0.3 m / 15 deg; KITTI: 2 m / 5 deg), so a regression in accuracy fails here before it
fails a benchmark. The KITTI poses shipped with the sample are approximate (tens of centimetres, see its README):
the KITTI test checks them at the dataset's criteria and checks the pose more tightly against a GICP refinement of
itself, whose residual does not depend on those poses.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.io import read_point_cloud, read_poses, to_open3d
from bufferx_o3d.transforms import inverse, make_transform, rotation_error, transform_points, translation_error
from bufferx_o3d.weights import bundled_weights_available

from conftest import random_rotation, shared_data

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="bundled weights not present")


@pytest.fixture(scope="module")
def match_pair():
    folder = shared_data("3dmatch_pair")
    return (
        read_point_cloud(folder / "source.ply"),
        read_point_cloud(folder / "target.ply"),
        np.loadtxt(folder / "gt.txt"),
    )


@pytest.fixture(scope="module")
def kitti_pair():
    folder = shared_data("kitti00_seq")
    poses = read_poses(folder / "poses_velo.txt")  # p_scan0 = P_k p_scank: scan 5 into scan 0 is P_5
    return read_point_cloud(folder / "scan_000005.ply"), read_point_cloud(folder / "scan_000000.ply"), poses[5]


def test_3dmatch_pair_registers_within_centimetres(match_pair):
    source, target, T_gt = match_pair
    result = BufferX().register(source, target)
    assert result.success, result.message
    # measured 0.048 m / 0.67 deg (seed 0)
    assert translation_error(result.transformation, T_gt) < 0.15
    assert rotation_error(result.transformation, T_gt) < 3.0
    # what bootstrapping chose on this 2.5 cm-thinned fragment: the documented 0.0178 m voxel
    assert result.voxel_size == pytest.approx(0.0178, abs=0.003)


def test_3dmatch_pair_registers_with_the_target_turned_arbitrarily(match_pair):
    source, target, T_gt = match_pair
    turn = make_transform(random_rotation(np.random.default_rng(5)), [0.3, -0.2, 0.1])
    result = BufferX().register(source, transform_points(turn, target))
    assert result.success, result.message
    truth = turn @ T_gt
    assert translation_error(result.transformation, truth) < 0.15
    assert rotation_error(result.transformation, truth) < 3.0  # measured 0.097 m / 1.5 deg


@pytest.mark.parametrize("preset", ["accurate", "fast"])
def test_kitti_scans_five_frames_apart_register(kitti_pair, preset):
    source, target, T_gt = kitti_pair
    result = BufferX(BufferXConfig.preset(preset)).register(source, target)
    assert result.success, result.message
    assert result.gravity_aligned  # a street LiDAR sweep: patch axes along gravity
    T = result.transformation
    assert translation_error(T, T_gt) < 2.0 and rotation_error(T, T_gt) < 5.0
    # GICP from our pose settles into the scans' own alignment; ours must already be close to it
    reg = o3d.pipelines.registration
    src, tgt = to_open3d(source).voxel_down_sample(0.3), to_open3d(target).voxel_down_sample(0.3)
    for pcd in (src, tgt):
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=1.0, max_nn=30))
    refined = np.asarray(
        reg.registration_generalized_icp(
            src,
            tgt,
            0.6,
            T,
            reg.TransformationEstimationForGeneralizedICP(),
            reg.ICPConvergenceCriteria(max_iteration=50),
        ).transformation
    )
    delta = inverse(refined) @ T
    assert np.linalg.norm(delta[:3, 3]) < 0.3 and rotation_error(delta, np.eye(4)) < 1.0
