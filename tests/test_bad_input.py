"""Every bad input gets a clear error naming the problem."""

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d import BufferX, BufferXConfig, compute_bufferx_feature
from bufferx_o3d.io import as_points, read_point_cloud, write_point_cloud
from bufferx_o3d.weights import WeightsError, load_network

GOOD = np.random.default_rng(0).random((500, 3))


@pytest.fixture(scope="module")
def reg(untrained_weights):
    return BufferX(BufferXConfig(), weights=untrained_weights)


@pytest.mark.parametrize(
    "cloud, message",
    [
        (np.zeros((0, 3)), "empty"),
        (np.array([[np.nan, 0, 0]] * 50 + list(GOOD[:50])), "NaN or inf"),
        (np.vstack([GOOD, [[np.inf, 1, 2]]]), "NaN or inf"),
        (GOOD[:5], "at least 16"),
        (np.ones((100, 3)), "coincide"),
        (np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), "collinear"),
        (GOOD[:, :2], r"\(N, 3\)"),
        (GOOD.T, "transpose|rows"),
        (np.array(["a", "b", "c"] * 30).reshape(-1, 3), "numeric"),
        (GOOD.reshape(-1), r"\(N, 3\)"),
    ],
)
def test_bad_clouds_raise_value_errors_naming_the_problem(reg, cloud, message):
    with pytest.raises(ValueError, match=message):
        reg.register(cloud, GOOD)
    with pytest.raises(ValueError, match=message):
        reg.register(GOOD, cloud)


def test_not_a_cloud_is_a_type_error():
    with pytest.raises(TypeError, match="expected an Open3D PointCloud"):
        as_points({"x": 1})


def test_dtypes_and_layouts_are_accepted():
    for arr in (
        GOOD.astype(np.float16),
        GOOD.astype(np.float32),
        (GOOD * 100).astype(np.int32),
        np.asfortranarray(GOOD),
        np.column_stack([GOOD, np.ones(len(GOOD))]),
    ):
        pts = as_points(arr)
        assert pts.shape == (500, 3) and pts.dtype == np.float64 and pts.flags.c_contiguous
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(GOOD))
    pcd.estimate_normals()
    assert as_points(pcd).shape == (500, 3)
    assert as_points(o3d.t.geometry.PointCloud(o3d.core.Tensor(GOOD))).shape == (500, 3)


def test_files_missing_empty_truncated_or_of_unknown_type(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        read_point_cloud(tmp_path / "missing.ply")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(ValueError, match="empty"):
        read_point_cloud(tmp_path / "empty.ply")
    with pytest.raises(ValueError, match="unsupported suffix"):
        (tmp_path / "a.obj").write_text("v 0 0 0\n")
        read_point_cloud(tmp_path / "a.obj")
    ply = write_point_cloud(tmp_path / "a.ply", GOOD)
    data = ply.read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[: len(data) - 100])
    with pytest.raises(ValueError, match="truncated"):
        read_point_cloud(tmp_path / "cut.ply")
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01garbage" * 10)
    with pytest.raises(ValueError, match="not a PLY"):
        read_point_cloud(tmp_path / "junk.ply")
    (tmp_path / "cut.bin").write_bytes(np.zeros(10, dtype=np.float32).tobytes())
    with pytest.raises(ValueError, match="truncated"):
        read_point_cloud(tmp_path / "cut.bin")
    (tmp_path / "bad.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(ValueError, match="npy"):
        read_point_cloud(tmp_path / "bad.npy")


def test_formats_round_trip(tmp_path):
    for suffix in (".ply", ".pcd", ".xyz", ".bin", ".npy", ".txt"):
        back = read_point_cloud(write_point_cloud(tmp_path / f"c{suffix}", GOOD))
        assert back.shape == GOOD.shape and np.abs(back - GOOD).max() < 1e-5, suffix


def test_without_bundled_weights_or_with_bad_ones_the_error_says_so(tmp_path, monkeypatch):
    import bufferx_o3d.weights as w

    monkeypatch.setattr(w, "BUNDLED_WEIGHTS", tmp_path / "none.pt")
    with pytest.raises(WeightsError, match="no bundled weights"):
        load_network(BufferXConfig())
    (tmp_path / "half.pt").write_bytes(b"PK\x03\x04half-written")
    with pytest.raises(WeightsError, match="corrupt"):
        BufferX(weights=tmp_path / "half.pt")


def test_feature_api_rejects_bad_scale_and_radius(untrained_weights):
    with pytest.raises(ValueError, match="scale"):
        compute_bufferx_feature(GOOD, scale="huge", weights=untrained_weights)
    with pytest.raises(ValueError, match="positive"):
        compute_bufferx_feature(GOOD, voxel_size=0.01, radius=-1.0, weights=untrained_weights)
