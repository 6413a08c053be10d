"""``benchmarks/slam_vs_kiss.py`` judged on synthetic inputs (the benchmark itself is not run here): the closures
read back from what ``bufferx slam`` writes, KISS-SLAM's local-map anchors, and the tables."""

from __future__ import annotations

import csv
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from bufferx_o3d.transforms import make_transform, relative_pose

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("slam_vs_kiss", ROOT / "benchmarks" / "slam_vs_kiss.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["slam_vs_kiss"] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    yield module
    del sys.modules["slam_vs_kiss"]


def _circle(n: int) -> list[np.ndarray]:
    poses = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c, s = np.cos(a + np.pi / 2), np.sin(a + np.pi / 2)
        poses.append(make_transform(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), [10 * np.cos(a), 10 * np.sin(a), 0]))
    return poses


def test_bufferx_slam_closures_are_read_back_and_judged_against_the_scans_ground_truth(bench, tmp_path):
    """A right and a wrong accepted closure and a rejected one, written by the command's own writers for a
    recording whose scan 3 was skipped: the benchmark counts 3 proposed, 2 accepted, 1 right, 1 wrong."""
    from bufferx_o3d.pipelines.loop_closure import LoopClosure
    from bufferx_o3d.pipelines.pose_graph import PoseGraph
    from bufferx_o3d.pipelines.readers.base import Frame
    from bufferx_o3d.pipelines.results import Results
    from bufferx_o3d.pipelines.sequence import Track, write_poses
    from bufferx_o3d.pipelines.writers import write_closures, write_frames

    gt = _circle(13)
    scans = [k for k in range(13) if k != 3]  # pose row r is scan scans[r]
    track = Track()
    for k in scans:
        track.add(Frame(k, f"{k:06d}.bin", None, np.zeros((10, 3))), gt[k])
    poses = [gt[k] for k in scans]
    off = make_transform(np.eye(3), [1.0, 0.0, 0.0])
    closures = [
        LoopClosure(1, 11, relative_pose(gt[12], gt[1]), 0.6, 0.05, 900, True, "accepted"),  # rows 1, 11: scans 1, 12
        LoopClosure(0, 10, relative_pose(gt[11], gt[0]) @ off, 0.5, 0.05, 800, True, "accepted"),  # 1 m off
        LoopClosure(2, 9, np.eye(4), 0.1, 0.2, 30, False, "fitness 0.10 < 0.30"),
    ]
    graph = PoseGraph.from_odometry(poses, closures)
    graph.write(tmp_path / "pose_graph.json")
    with Results(tmp_path) as results:  # the command's own writers, moved into tmp_path as a run's results are
        write_closures(results, closures, track)
        write_frames(results, "frames.txt", track)
        results.commit()
    write_poses(tmp_path / "poses_kitti.txt", poses)
    write_poses(tmp_path / "odometry_kitti.txt", poses)

    indices, read, odometry, found = bench.read_bufferx_slam(tmp_path)
    assert indices == scans and len(read) == len(odometry) == 12
    assert [(c.target, c.source, c.accepted) for c in found] == [(1, 12, True), (0, 11, True), (2, 10, False)]
    assert bench.judge(found, gt) == (3, 2, 1, 1)
    assert bench.judge(found, None) == (3, 2, None, None)


def test_kiss_slam_local_maps_are_anchored_at_the_scan_before_their_first(bench):
    # map 0 holds scans 0-4; map 1's trajectory starts at its keypose, scan 4, then scans 5-7; map 2: 7, then 8-9
    assert bench.keypose_scans([5, 4, 3]) == [0, 4, 7]
    assert bench.keypose_scans([1]) == [0]


def test_the_tables_mark_what_does_not_apply_and_the_wrong_closures(bench, tmp_path):
    common = dict(scans=10, duration_s=5.0, completed=True, exit_code=0, wall_s=12.0, cpu_s=10.0, peak_rss_mb=600.0)
    rows = [
        bench.Row(
            "handheld-vlp16",
            "bufferx-slam",
            ate_m=0.25,
            ate_odometry_m=1.5,
            closures_proposed=4,
            closures_accepted=3,
            closures_right=2,
            closures_wrong=1,
            **common,
        ),  # fmt: skip
        bench.Row("bag-sick", "kiss-icp", **common),
    ]
    bench.write_tables(rows, tmp_path)
    md = (tmp_path / "table.md").read_text().splitlines()
    assert len(md) == 4
    first, second = ([c.strip() for c in line.strip("|").split("|")] for line in md[2:])
    assert first[5:10] == ["0.250 m", "1.500 m", "3", "2", "**1**"] and first[12] == "2.00x"
    assert second[5:10] == ["—"] * 5
    assert [bench.Row(**r) for r in json.loads((tmp_path / "table.json").read_text())] == rows
    with open(tmp_path / "table.csv") as f:
        assert [r["method"] for r in csv.DictReader(f)] == ["bufferx-slam", "kiss-icp"]
