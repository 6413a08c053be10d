"""The local refinement stage: real Open3D, real simulated scans and the real pairs of ../shared/data."""

from __future__ import annotations

import numpy as np
import pytest

from bufferx_o3d import BufferX, BufferXConfig, transforms
from bufferx_o3d.config import RefinementConfig
from bufferx_o3d.datasets.samples import load_shared_samples
from bufferx_o3d.refinement import correspondence_distances, refine_pose
from bufferx_o3d.sampling import voxel_down
from bufferx_o3d.sim import generate_pairs
from bufferx_o3d.transforms import rotation_error, translation_error

from conftest import shared_data


def perturb(T: np.ndarray, degrees: float, shift: float, seed: int = 0) -> np.ndarray:
    """``T`` followed by a rotation of ``degrees`` about a random axis and a ``shift``."""
    return transforms.perturb(T, shift, degrees, np.random.default_rng(seed))


def centred_pair(source, target, T_gt, voxel):
    """Voxelized, centred clouds (as the pipeline hands them to the refinement) and the pose between them."""
    s, t = voxel_down(source, voxel), voxel_down(target, voxel)
    mu_s, mu_t = s.mean(axis=0), t.mean(axis=0)
    T = T_gt.copy()
    T[:3, 3] = T_gt[:3, :3] @ mu_s + T_gt[:3, 3] - mu_t
    return s - mu_s, t - mu_t, T


def anchors_of(points: np.ndarray, n: int = 60) -> np.ndarray:
    return points[np.random.default_rng(1).choice(len(points), n, replace=False)]


@pytest.fixture(scope="module")
def modality_pairs(room_pair):
    """One pair per modality: RGB-D fragments, a spinning LiDAR, an object-scale range scanner (voxel, pair)."""
    kitti = generate_pairs("kitti-like", 1, 5200)[0]
    objects = generate_pairs("objects-like", 1, 5200)[0]
    return {
        "rgbd": (0.035, room_pair),
        "lidar": (0.1, (kitti.source, kitti.target, kitti.T_gt)),
        "object": (0.002, (objects.source, objects.target, objects.T_gt)),
    }


@pytest.mark.parametrize("modality", ["rgbd", "lidar", "object"])
@pytest.mark.parametrize("method", ["point_to_plane", "generalized_icp"])
def test_refinement_removes_a_keypoint_sized_error(modality_pairs, modality, method):
    """From a pose off by the error an FPS-keypoint pose has (a few voxels, ~2 deg), ICP gets within a voxel."""
    voxel, (source, target, T_gt) = modality_pairs[modality]
    s, t, T = centred_pair(source, target, T_gt, voxel)
    distance = 6 * voxel  # the solver's inlier distance: 3 voxels or half a keypoint spacing, whichever is larger
    init = perturb(T, 2.0, 2.5 * voxel)
    assert translation_error(init, T) > 2 * voxel
    out = refine_pose(
        s, t, init, voxel, distance, anchors_of(s), RefinementConfig(method=method), np.random.default_rng(0)
    )
    assert out.accepted, out.message
    assert translation_error(out.transformation, T) < 0.5 * translation_error(init, T)
    assert translation_error(out.transformation, T) < voxel
    assert rotation_error(out.transformation, T) < 0.5
    assert 0.0 < out.fitness <= 1.0 and 0.0 < out.inlier_rmse < out.fine_distance


def test_a_wrong_pose_is_not_refined_into_acceptance(modality_pairs):
    """A pose 25 deg off: whatever ICP does from there, the refined pose is not accepted and the input comes back."""
    voxel, (source, target, T_gt) = modality_pairs["rgbd"]
    s, t, T = centred_pair(source, target, T_gt, voxel)
    wrong = perturb(T, 25.0, 0.3, seed=3)
    out = refine_pose(s, t, wrong, voxel, 3 * voxel, anchors_of(s), RefinementConfig(), np.random.default_rng(0))
    assert not out.accepted
    assert np.array_equal(out.transformation, wrong)
    assert "rejected" in out.message or "skipped" in out.message


def test_the_motion_bound_rejects_a_far_move(modality_pairs):
    """A right answer that is too far from the solver's pose for its consensus is still rejected: the refinement
    only polishes, it does not search."""
    voxel, (source, target, T_gt) = modality_pairs["rgbd"]
    s, t, T = centred_pair(source, target, T_gt, voxel)
    init = perturb(T, 2.0, 4 * voxel, seed=5)
    cfg = RefinementConfig()
    tight = refine_pose(
        s,
        t,
        init,
        voxel,
        3 * voxel,
        anchors_of(s),
        cfg.model_copy(update={"max_motion_factor": 0.5}),
        np.random.default_rng(0),
    )
    assert not tight.accepted and "moves the consensus inliers" in tight.message
    loose = refine_pose(s, t, init, voxel, 3 * voxel, anchors_of(s), cfg, np.random.default_rng(0))
    assert loose.accepted, loose.message


def test_degenerate_geometry_falls_back_without_raising():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (4000, 2)), np.zeros(4000)]
    T = np.eye(4)
    T[:3, 3] = [0.01, 0.0, 0.0]
    cfg = RefinementConfig()
    out = refine_pose(plane, plane, T, 0.02, 0.06, plane[:50], cfg, rng)
    assert not out.accepted and "six degrees of freedom" in out.message
    assert np.array_equal(out.transformation, T)
    # No overlap at all: nothing to fit.
    far = plane + [100.0, 0.0, 0.0]
    out = refine_pose(plane, far, T, 0.02, 0.06, plane[:50], cfg, rng)
    assert not out.accepted and "no source point" in out.message and np.isfinite(out.fitness)
    # Points on a line have no normals worth the name.
    line = np.c_[np.linspace(0, 1, 500), np.zeros(500), np.zeros(500)]
    out = refine_pose(line, line, T, 0.02, 0.06, line[:20], cfg, rng)
    assert not out.accepted and np.array_equal(out.transformation, T)
    # Very few points (fewer than the normal neighbourhood).
    few = rng.normal(size=(8, 3))
    out = refine_pose(few, few, np.eye(4), 0.02, 0.06, few, cfg, rng)
    assert np.all(np.isfinite(out.transformation)) and np.isfinite(out.fitness)


def test_correspondence_distances_shrink_to_the_fine_one():
    d = correspondence_distances(0.6, 0.03, 3)
    assert d[0] == pytest.approx(0.6) and d[-1] == pytest.approx(0.03) and d[0] > d[1] > d[2]
    assert correspondence_distances(0.01, 0.03, 3) == [0.03]
    assert correspondence_distances(0.6, 0.03, 1) == [0.03]


def test_refinement_config_by_name():
    assert BufferXConfig(refinement="none").refinement.method == "none"
    assert BufferXConfig().refinement.method == "point_to_plane"
    for preset in ("accurate", "balanced", "fast"):
        assert BufferXConfig.preset(preset).refinement.method == "point_to_plane"
    with pytest.raises(ValueError):
        BufferXConfig(refinement="nearest_neighbour")


def test_none_is_the_unrefined_pose_bit_for_bit(room_pair):
    """refinement='none' returns exactly the solver's pose, which the refined run reports as unrefined."""
    source, target, T_gt = room_pair
    fast = BufferXConfig.preset("fast")
    refined = BufferX(fast).register(source, target)
    raw = BufferX(fast.model_copy(update={"refinement": RefinementConfig(method="none")})).register(source, target)
    assert refined.success and raw.success
    assert np.array_equal(raw.transformation, refined.unrefined_transformation)
    assert not raw.refined and raw.message == ""
    assert refined.refined, refined.message
    assert translation_error(refined.transformation, T_gt) < translation_error(raw.transformation, T_gt)
    assert translation_error(refined.transformation, T_gt) < 0.035  # within a voxel of the thinned fragment
    assert set(refined.timings) >= {"solver", "refinement"} and refined.timings["refinement"] > 0


def test_a_plane_registers_without_nan(untrained_weights):
    """The whole pipeline on a plane (legal input): no exception, no NaN; whatever it returns is a rigid pose."""
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-2, 2, (6000, 2)), 0.002 * rng.normal(size=6000)]
    out = BufferX(BufferXConfig.preset("fast"), weights=untrained_weights).register(plane, plane + [0.05, 0, 0])
    assert np.all(np.isfinite(out.transformation)) and np.isfinite(out.fitness)
    R = out.transformation[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-6)
    if out.success and not out.refined:
        assert "refinement" in out.message


def _real_pair(name: str):
    folder = {"3dmatch": "3dmatch_pair", "kitti": "kitti00_seq"}[name]
    shared_data(folder)  # skips when the sample is absent
    pair = next(p for p in load_shared_samples(shared_data()) if p.dataset == f"{name}-sample")
    return pair.source, pair.target, pair.T_gt


def icp_optimum(source, target, init, voxel, distances):
    """The pose the scans themselves support: Open3D's point-to-plane ICP from ``init`` (the shipped ground truth,
    which is good to ~0.1 m on the 3DMatch demo pair and tens of centimetres on KITTI only), coarse to fine."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(voxel_down(np.asarray(source), voxel)))
    t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(voxel_down(np.asarray(target), voxel)))
    t.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    T = init
    for d in distances:
        T = reg.registration_icp(
            s, t, d, T, reg.TransformationEstimationPointToPlane(), reg.ICPConvergenceCriteria(max_iteration=100)
        ).transformation
    return np.asarray(T)


@pytest.mark.parametrize("name", ["3dmatch", "kitti"])
def test_refinement_on_the_real_pairs(name):
    """On real scans the refined pose lands on the ICP optimum, much closer than the solver's pose."""
    source, target, T_gt = _real_pair(name)
    out = BufferX().register(source, target)
    assert out.success and out.refined, out.message
    voxel, distances = {"3dmatch": (0.025, (0.2, 0.08, 0.04)), "kitti": (0.1, (2.0, 0.6, 0.2))}[name]
    best = icp_optimum(source, target, T_gt, voxel, distances)
    raw_rte, raw_rre = (
        translation_error(out.unrefined_transformation, best),
        rotation_error(out.unrefined_transformation, best),
    )
    rte, rre = translation_error(out.transformation, best), rotation_error(out.transformation, best)
    assert rte < 0.5 * raw_rte and rre < 0.5 * raw_rre, (raw_rte, raw_rre, rte, rre)
    # Two ICPs with other subsets and normals still differ by up to ~0.9 deg on the (fairly flat) 3DMatch pair.
    tolerance = {"3dmatch": (0.03, 1.0), "kitti": (0.1, 0.2)}[name]
    assert rte < tolerance[0] and rre < tolerance[1], (rte, rre)
    assert 0 < out.fitness <= 1 and 0 < out.inlier_rmse < out.inlier_distance


def test_the_numpy_generalized_icp_step_is_open3d_s(room_pair):
    """:func:`generalized_icp_step` gives the update Open3D's TransformationEstimationForGeneralizedICP computes for the
    same pairs and plane covariances, on the simulated room pair's points and normals (a wrong sign of its rotation
    Jacobian, or a covariance summed the wrong way, would move it by far more than the tolerance)."""
    import open3d as o3d

    from bufferx_o3d.refinement import GICP_EPSILON, Surface, generalized_icp_step

    source, target, T_gt = room_pair
    s, t = voxel_down(source, 0.05), voxel_down(target, 0.05)
    T = perturb(T_gt, 2.0, 0.05)
    surface_s, surface_t = Surface(s, 16, 0.0), Surface(t, 16, 0.0)
    moved = transforms.transform_points(T, s)
    idx, d = surface_t.nearest(moved)
    keep = np.flatnonzero(d < 0.2)
    n_s = surface_s.normals(np.arange(len(s)))[0][keep] @ T[:3, :3].T
    n_t = surface_t.normals(idx[keep])[0]
    ours = generalized_icp_step(moved[keep], t[idx[keep]], n_s, n_t)

    def cloud(points: np.ndarray, normals: np.ndarray) -> o3d.geometry.PointCloud:
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        pcd.covariances = o3d.utility.Matrix3dVector(
            np.eye(3) - (1.0 - GICP_EPSILON) * np.einsum("ni,nj->nij", normals, normals)
        )
        return pcd

    pairs = o3d.utility.Vector2iVector(np.repeat(np.arange(len(keep), dtype=np.int32)[:, None], 2, axis=1))
    theirs = o3d.pipelines.registration.TransformationEstimationForGeneralizedICP().compute_transformation(
        cloud(moved[keep], n_s), cloud(t[idx[keep]], n_t), pairs
    )
    assert len(keep) > 1000
    assert rotation_error(ours, np.eye(4)) > 0.1  # a real step, not the identity of a failed solve
    np.testing.assert_allclose(ours, np.asarray(theirs), atol=1e-9)
    # the step moves the pose toward the truth
    assert translation_error(ours @ T, T_gt) < translation_error(T, T_gt)
