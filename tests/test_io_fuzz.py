"""Fuzzed files and arrays: the readers return clean points or raise ValueError, nothing else."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from bufferx_o3d.io import as_points, read_point_cloud, write_point_cloud

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def check(path):
    try:
        pts = read_point_cloud(path)
    except ValueError:
        return
    assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) > 0
    assert pts.dtype == np.float64 and np.isfinite(pts).all()


@pytest.fixture(scope="module")
def valid_ply_bytes(tmp_path_factory):
    p = write_point_cloud(tmp_path_factory.mktemp("seed") / "a.ply", np.random.default_rng(0).random((50, 3)))
    return p.read_bytes()


@SETTINGS
@given(data=st.binary(max_size=2000), suffix=st.sampled_from([".ply", ".pcd", ".xyz", ".bin", ".npy", ".txt"]))
def test_random_bytes_never_crash_the_readers(tmp_path, data, suffix):
    path = tmp_path / f"f{suffix}"
    path.write_bytes(data)
    check(path)


@SETTINGS
@given(
    cut=st.integers(min_value=0, max_value=2000),
    flip=st.integers(min_value=0, max_value=2000),
    byte=st.integers(0, 255),
)
def test_damaged_ply_files_are_rejected_or_read_cleanly(tmp_path, valid_ply_bytes, cut, flip, byte):
    data = bytearray(valid_ply_bytes[: max(1, len(valid_ply_bytes) - cut)])
    data[flip % len(data)] = byte
    path = tmp_path / "d.ply"
    path.write_bytes(bytes(data))
    check(path)


@SETTINGS
@given(
    arr=arrays(
        dtype=st.sampled_from([np.float16, np.float32, np.float64, np.int16, np.int64]),
        shape=st.tuples(st.integers(0, 40), st.integers(0, 6)),
    )
)
def test_arrays_of_any_shape_and_dtype_give_points_or_value_error(arr):
    try:
        pts = as_points(arr)
    except ValueError:
        return
    assert pts.shape == (arr.shape[0], 3) and np.isfinite(pts).all()
