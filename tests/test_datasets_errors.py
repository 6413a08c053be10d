"""Missing or malformed dataset files raise errors that name the file and the problem."""

import numpy as np
import pytest

from bufferx_o3d.datasets import get_dataset, get_suite, list_datasets
from bufferx_o3d.io import read_bin_scan, read_info, read_kitti_calib, read_log, read_poses, write_log


def test_missing_roots_and_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="KITTI root"):
        get_dataset("kitti", tmp_path / "nowhere")
    (tmp_path / "sequences" / "08").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="calib.txt"):
        get_dataset("kitti", tmp_path, sequences=["08"])
    with pytest.raises(FileNotFoundError, match="'09'"):
        get_dataset("kitti", tmp_path, sequences=["09"])
    with pytest.raises(FileNotFoundError, match="gazebo_summer"):
        get_dataset("eth", tmp_path)
    with pytest.raises(FileNotFoundError, match="gt.log"):
        get_dataset("3dmatch", tmp_path)


def test_fragment_missing_at_load_time(tmp_path):
    write_log(tmp_path / "s" / "gt.log", {(0, 1): np.eye(4)}, 2)
    ds = get_dataset("3dmatch", tmp_path)
    with pytest.raises(FileNotFoundError, match="cloud_bin_0.ply"):
        ds[0]
    with pytest.raises(IndexError, match="out of range"):
        ds[5]


def test_malformed_text_files(tmp_path):
    bad_log = tmp_path / "gt.log"
    bad_log.write_text("0 1 2\n1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    with pytest.raises(ValueError, match="whole number"):
        read_log(bad_log)
    bad_log.write_text("0 1 2\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 x 1\n")
    with pytest.raises(ValueError, match=r"gt.log:5: expected numbers"):
        read_log(bad_log)
    info = tmp_path / "gt.info"
    info.write_text("0 1 2\n" + "1 0 0 0 0 0\n" * 5 + "1 0 0\n")
    with pytest.raises(ValueError, match="expected 6 numbers"):
        read_info(info)
    poses = tmp_path / "poses.txt"
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(ValueError, match="12 numbers"):
        read_poses(poses)
    calib = tmp_path / "calib.txt"
    calib.write_text("P0: 1 2 3\n")
    with pytest.raises(ValueError, match="no 'Tr:' line"):
        read_kitti_calib(calib)
    scan = tmp_path / "000000.bin"
    np.zeros(7, dtype="<f4").tofile(scan)
    with pytest.raises(ValueError, match="3-float32 records"):
        read_bin_scan(scan, 3)


def test_generic_needs_one_pose_per_scan(tmp_path):
    (tmp_path / "scans").mkdir()
    for k in range(3):
        np.save(tmp_path / "scans" / f"{k}.npy", np.random.default_rng(k).normal(size=(20, 3)))
    np.savetxt(tmp_path / "poses.txt", np.tile(np.eye(4)[:3].ravel(), (2, 1)))
    with pytest.raises(ValueError, match="2 poses for 3 scans"):
        get_dataset("generic", tmp_path)


def test_registry_errors_and_names():
    names = list_datasets()
    assert "kitti" in names and "kitti-like" in names and "kaist-hetero-like" in names
    with pytest.raises(ValueError, match="unknown dataset 'kiti'"):
        get_dataset("kiti", "/tmp")
    with pytest.raises(ValueError, match="root folder"):
        get_dataset("kitti")
    with pytest.raises(ValueError, match="takes no root"):
        get_dataset("kitti-like", "/tmp")
    with pytest.raises(ValueError, match="unknown suite"):
        get_suite("toy")
    with pytest.raises(ValueError, match="give the root"):
        get_suite("real")
    assert [d.name for d in get_suite("sim", ["kitti", "eth"], pairs_per_dataset=2)] == ["kitti-like", "eth-like"]
