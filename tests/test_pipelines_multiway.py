"""Multiway registration and multi-session alignment end to end on real KITTI scans (KISS-ICP, GTSAM, Open3D)."""

from __future__ import annotations

from functools import partial

import numpy as np
import open3d as o3d
import pytest

from bufferx_o3d.io import read_point_cloud, write_point_cloud
from bufferx_o3d.metrics import absolute_trajectory_error
from bufferx_o3d.pipelines.baseline import registration_fpfh_ransac
from bufferx_o3d.pipelines.mapping import write_map
from bufferx_o3d.pipelines.multi_session import MultiSessionConfig, Session, SessionAlignmentError, align_sessions
from bufferx_o3d.pipelines.multiway import multiway_registration
from bufferx_o3d.pipelines.odometry import compute_odometry
from bufferx_o3d.pipelines.sequence import read_poses, read_scan_folder, write_poses
from bufferx_o3d.sampling import voxel_down

from conftest import shared_data

# FPFH + RANSAC stands in for BUFFER-X where the test needs correct global poses without trained weights.
fpfh = partial(registration_fpfh_ransac, max_iterations=20_000)


@pytest.fixture(scope="module")
def kitti():
    folder = shared_data("kitti00_seq")
    scans = [voxel_down(read_point_cloud(p), 0.2) for p in sorted(folder.glob("scan_*.ply"))]
    return scans, read_poses(folder / "poses_velo.txt")


def test_sequence_io_round_trip(tmp_path, kitti) -> None:
    scans, gt = kitti
    assert len(scans) == len(gt) == 6
    for k, s in enumerate(scans[:3]):
        write_point_cloud(tmp_path / f"{k:06d}.bin", s)
    back = read_scan_folder(tmp_path)
    assert [len(s) for s in back] == [len(s) for s in scans[:3]]
    np.testing.assert_allclose(back[1], scans[1], atol=1e-4)
    np.testing.assert_allclose(read_poses(write_poses(tmp_path / "poses.txt", gt)), gt, atol=1e-8)
    with pytest.raises(FileNotFoundError):
        read_scan_folder(tmp_path / "missing")
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="12 numbers"):
        read_poses(tmp_path / "bad.txt")


def test_multiway_registration_builds_a_consistent_map(tmp_path, kitti) -> None:
    scans, gt = kitti
    scans, gt = scans[:3], gt[:3]
    result = multiway_registration(scans, fpfh)
    assert all(e.accepted for e in result.odometry), [e.reason for e in result.odometry]
    assert len(result.closures) >= 1 and all(c.accepted for c in result.closures)
    # ~0.7 m per frame forward (ICP's figure; the shipped poses say 0.86 m and are trusted to tens of cm).
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(result.poses[:-1], result.poses[1:])]
    assert all(0.5 < s < 0.95 for s in steps), steps
    assert absolute_trajectory_error(result.poses, gt) < 0.3
    np.testing.assert_allclose(result.poses[0], np.eye(4), atol=1e-6)
    # Exports: merged PLY map and an Open3D pose graph.
    path = write_map(tmp_path / "map.ply", scans, result.poses, result.scale.voxel_size)
    merged = read_point_cloud(path)
    assert 0.3 * sum(map(len, scans)) > len(merged) > max(map(len, scans)) * 0.3
    graph = o3d.io.read_pose_graph(str(result.graph.write(tmp_path / "graph.json")))
    assert len(graph.nodes) == 3 and len(graph.edges) == 2 + len(result.closures)


def test_session_alignment_needs_agreeing_closures(kitti) -> None:
    # The success path (two simulated sessions, different LiDARs) runs in tests/test_pipelines_session_map.py.
    scans, _ = kitti
    a = Session(scans[:3], compute_odometry(scans[:3]))
    b = Session(scans[3:], compute_odometry(scans[3:]))
    with pytest.raises(SessionAlignmentError, match="1 agreeing inter-session closures at 1 distinct places"):
        align_sessions(a, b, fpfh, MultiSessionConfig(keyframes_per_session=1, min_consensus=2))
    with pytest.raises(ValueError, match="poses"):
        Session(scans[:3], compute_odometry(scans[:2]))
