"""Every method through the one interface, on the real 3DMatch pair in /work/shared/data (skipped without it)."""

from pathlib import Path

import numpy as np
import pytest

from bufferx_o3d.benchmark.methods import (
    ALL_METHODS,
    FpfhFgr,
    FpfhRansac,
    MethodOptions,
    MethodUnavailable,
    bufferx_config,
    build_method,
    downsample,
    parse_method,
    parse_methods,
)
from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.io import read_point_cloud
from bufferx_o3d.metrics import SuccessCriteria, score_registration
from bufferx_o3d.transforms import as_transform

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "3dmatch_pair"
CRITERIA = SuccessCriteria(rte=0.3, rre=15.0)


@pytest.fixture(scope="module")
def pair():
    if not DATA.is_dir():
        pytest.skip(f"no real data at {DATA}")
    return read_point_cloud(DATA / "source.ply"), read_point_cloud(DATA / "target.ply"), np.loadtxt(DATA / "gt.txt")


def test_fpfh_ransac_registers_the_real_pair(pair):
    src, tgt, T_gt = pair
    result = FpfhRansac(0.05, iterations=5000).register(src, tgt)
    assert result.found and set(result.timings) == {"downsample", "features", "solver"}
    assert score_registration(result.transformation, T_gt, CRITERIA).success
    again = FpfhRansac(0.05, iterations=5000).register(src, tgt)
    np.testing.assert_array_equal(again.transformation, result.transformation)  # seeded


def test_fpfh_fgr_returns_a_rigid_pose(pair):
    src, tgt, _ = pair
    result = FpfhFgr(0.05).register(src, tgt)
    as_transform(result.transformation)
    assert result.details["voxel_size"] == 0.05 and result.timings["solver"] > 0


def test_baselines_thin_dense_clouds_to_the_point_cap(pair):
    src, tgt, _ = pair
    result = FpfhRansac(0.02, iterations=200, max_points=800).register(src, tgt)
    assert result.details["points"] == [800, 800]
    assert len(downsample(src, 0.02)) > 5000
    np.testing.assert_array_equal(downsample(src, 0.02, 800, seed=1), downsample(src, 0.02, 800, seed=1))


def test_a_voxel_too_large_leaves_no_pose(pair):
    src, tgt, _ = pair
    result = FpfhRansac(5.0, iterations=100).register(src, tgt)
    assert not result.found and "fewer than" in result.details["message"]
    np.testing.assert_array_equal(result.transformation, np.eye(4))


def test_kiss_matcher_registers_the_real_pair(pair):
    pytest.importorskip("kiss_matcher")
    src, tgt, T_gt = pair
    result = build_method(parse_method("kiss-matcher"), MethodOptions(default_voxel=0.05)).register(src, tgt)
    assert result.found and score_registration(result.transformation, T_gt, CRITERIA).success
    assert {"features", "matching", "solver"} <= set(result.timings)


def test_untrained_bufferx_runs_and_returns_a_rigid_pose(pair):
    src, tgt, _ = pair
    options = MethodOptions(allow_untrained=True, bufferx_overrides=(("patch", "num_keypoints", 150),))
    method = build_method(parse_method("bufferx-rm"), options)
    result = method.register(src, tgt)
    as_transform(result.transformation)
    assert result.details["scales_used"] == ["middle"] and result.details["voxel_size"] > 0
    assert result.timings["descriptor"] > 0


def test_bufferx_needs_weights_unless_told_otherwise():
    from bufferx_o3d.weights import bundled_weights_available

    if bundled_weights_available():
        pytest.skip("bundled weights exist")
    with pytest.raises(MethodUnavailable, match="weights"):
        build_method(parse_method("bufferx"), MethodOptions())


def test_variant_configs():
    opts = MethodOptions(ransac_iterations=1234, seed=7)
    assert bufferx_config("bufferx-rm", opts).scales == ("middle",)
    km = bufferx_config("bufferx-km", opts)
    assert km.matching.solver == "kiss_matcher" and km.matching.ransac_iterations == 1234 and km.seed == 7
    with pytest.raises(ValueError, match="unknown BUFFER-X setting"):
        bufferx_config("bufferx", MethodOptions(bufferx_overrides=(("patch", "keypoints", 5),)))


def test_speed_presets_are_the_config_presets():
    opts = MethodOptions(seed=3)
    fast, balanced = bufferx_config("bufferx-fast", opts), bufferx_config("bufferx-balanced", opts)
    assert fast.scales == BufferXConfig.preset("fast").scales and fast.patch.num_keypoints == 1000
    assert balanced.early_exit_inliers == BufferXConfig.preset("balanced").early_exit_inliers and balanced.seed == 3
    fp32 = bufferx_config("bufferx-fp32", opts)
    assert fp32.precision == "fp32" and fp32.scales == BufferXConfig().scales
    assert [m.key for m in parse_methods("speed")][:4] == [
        "bufferx",
        "bufferx-raw",
        "bufferx-paper",
        "bufferx-balanced",
    ]
    raw = bufferx_config("bufferx-raw", opts)
    assert raw.refinement.method == "none" and BufferXConfig().refinement.method == "point_to_plane"
    assert raw.model_dump(exclude={"refinement"}) == bufferx_config("bufferx", opts).model_dump(exclude={"refinement"})
    assert "bufferx-fast" not in [m.key for m in parse_methods("all")]
    paper = bufferx_config("bufferx-paper", opts)
    assert paper.patch.num_keypoints == 1500 and paper.refinement.method == "none" and paper.seed == 3


def test_method_names():
    assert [m.key for m in parse_methods("all")] == list(ALL_METHODS)
    spec = parse_method("fpfh-fgr+oracle")
    assert spec.oracle and spec.base == "fpfh-fgr" and spec.label == "FPFH + FGR + oracle"
    with pytest.raises(ValueError, match="unknown method 'ransac'"):
        parse_methods("bufferx,ransac")
    with pytest.raises(ValueError, match="repeat"):
        parse_methods("bufferx,bufferx")
    with pytest.raises(ValueError, match="oracle voxel"):
        build_method(spec, MethodOptions())
    with pytest.raises(ValueError, match="positive"):
        FpfhRansac(-0.1)
    two = parse_methods("bufferx@sim3dmatch,bufferx-fast@runs/x.pt")  # one run, two checkpoints
    assert [(m.base, m.weights) for m in two] == [("bufferx", "sim3dmatch"), ("bufferx-fast", "runs/x.pt")]
    assert two[0].label.endswith("[sim3dmatch]") and two[0].label.startswith("BUFFER-X")
    with pytest.raises(ValueError, match="only BUFFER-X methods take a checkpoint"):
        parse_method("fpfh-ransac@sim3dmatch")
