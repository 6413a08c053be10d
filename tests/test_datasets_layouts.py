"""Every dataset layout, written as tiny synthetic files: pairs found by the protocol, ground truth in our
convention (``target = T_gt @ source`` point by point, since each scan is one world cloud seen from a pose)."""

import math
from pathlib import Path

import numpy as np

from bufferx_o3d.datasets import get_dataset
from bufferx_o3d.io import write_info, write_log, write_point_cloud, write_poses
from bufferx_o3d.metrics import compute_information_matrix
from bufferx_o3d.transforms import transform_points

WORLD = np.random.default_rng(0).uniform(-8, 8, size=(60, 3))


def pose(x: float, y: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    a = math.radians(yaw_deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[:3, 3] = [x, y, 0.3]
    return T


def seen_from(T_world_sensor: np.ndarray) -> np.ndarray:
    Tinv = np.linalg.inv(T_world_sensor)
    return transform_points(Tinv, WORLD)


def write_bin(path: Path, pts: np.ndarray, columns: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = np.zeros((len(pts), columns), dtype="<f4")
    rec[:, :3] = pts
    rec.tofile(path)


def assert_gt_aligns(pair) -> None:
    moved = transform_points(pair.T_gt, pair.source)
    np.testing.assert_allclose(moved, pair.target, atol=2e-3)


def write_sequence(folder: Path, poses: list, scans: str, suffix: str, poses_name: str, columns: int = 4) -> None:
    for k, T in enumerate(poses):
        path = folder / scans / f"{k:06d}{suffix}"
        if suffix == ".bin":
            write_bin(path, seen_from(T), columns)
        else:
            write_point_cloud(path, seen_from(T))
    write_poses(folder / poses_name, np.stack(poses))


def line(n: int, step: float, y: float = 0.0) -> list:
    return [pose(step * k, y, yaw_deg=3.0 * k) for k in range(n)]


def write_fragments(
    scene: Path, poses: list, name: str, log_maps_target_to_source: bool, with_info: bool = False
) -> dict:
    for i, T in enumerate(poses):
        write_point_cloud(scene / name.format(i), seen_from(T))
    log, info = {}, {}
    for i, j in [(0, 1), (0, 2), (1, 2)]:
        T_gt = np.linalg.inv(poses[j]) @ poses[i]  # source i into target j
        log[(i, j)] = np.linalg.inv(T_gt) if log_maps_target_to_source else T_gt
        info[(i, j)] = compute_information_matrix(seen_from(poses[j]))
    write_log(scene / "gt.log", log, len(poses))
    if with_info:
        write_info(scene / "gt.info", info, len(poses))
    return info


def test_threedmatch_reads_log_and_info(tmp_path):
    info = write_fragments(tmp_path / "3dm" / "kitchen", line(3, 0.5), "cloud_bin_{}.ply", True, with_info=True)
    ds = get_dataset("3dmatch", tmp_path / "3dm")
    assert len(ds) == 3 and ds.criteria.rmse == 0.2 and ds.pair_id(1) == "kitchen/0_2"
    for pair in ds:
        assert_gt_aligns(pair)
    np.testing.assert_allclose(ds[0].info, info[(0, 1)], rtol=1e-9)
    assert len(get_dataset("3dmatch", tmp_path / "3dm", skip_consecutive=True)) == 1


def test_threedlomatch_takes_ground_truth_from_its_own_folder(tmp_path):
    write_fragments(tmp_path / "fragments" / "hotel", line(3, 0.5), "cloud_bin_{}.ply", True)
    (tmp_path / "fragments" / "hotel" / "gt.log").rename(tmp_path / "gt.log")
    (tmp_path / "lo" / "hotel").mkdir(parents=True)
    (tmp_path / "gt.log").rename(tmp_path / "lo" / "hotel" / "gt.log")
    ds = get_dataset("3dlomatch", tmp_path / "fragments", gt_root=tmp_path / "lo")
    assert ds.name == "3dlomatch" and ds.criteria.rte == 0.3 and ds.criteria.rre == 15.0  # no gt.info
    assert_gt_aligns(ds[2])


def test_eth_uses_the_hokuyo_names(tmp_path):
    for scene in ("gazebo_summer", "gazebo_winter", "wood_autmn", "wood_summer"):
        write_fragments(tmp_path / scene, line(3, 2.0), "Hokuyo_{}.ply", True)
    ds = get_dataset("eth", tmp_path)
    assert len(ds) == 12 and (ds.criteria.rte, ds.criteria.rre) == (0.3, 2.0)
    assert_gt_aligns(ds[5])


def test_scannetpp_logs_store_source_to_target(tmp_path):
    write_fragments(tmp_path / "iph" / "s1" / "iphone", line(3, 0.4), "tsdf/cloud_bin_{}.ply", False)
    write_fragments(tmp_path / "faro" / "s1" / "scans", line(3, 1.0), "trans_faro_1800x900_scanner_{}.ply", False)
    for name, root in (("scannetpp-iphone", "iph"), ("scannetpp-faro", "faro")):
        ds = get_dataset(name, tmp_path / root)
        assert len(ds) == 3 and ds.criteria.rte == 0.3
        assert_gt_aligns(ds[1])


def kitti_poses() -> list:
    # Frame 15 is the first more than 10 m from frame 0 -> pair (0, 14); frames 15..58 creep 9.9 m and frame 59
    # jumps -> pair (15, 58), the pair FCGF drops.
    xs = [0.0] * 15 + [10.5 + j * 9.9 / 43 for j in range(44)] + [21.0]
    return [pose(x, yaw_deg=0.1 * k) for k, x in enumerate(xs)]


def test_kitti_protocol_calibration_and_excluded_pair(tmp_path):
    Tr = pose(0.27, -0.08, yaw_deg=90.0)  # Velodyne -> camera 0
    velo = kitti_poses()
    seq = tmp_path / "sequences" / "08"
    for k in (0, 14, 15, 58, 59):
        write_bin(seq / "velodyne" / f"{k:06d}.bin", seen_from(velo[k]), 4)
    cam = [P @ np.linalg.inv(Tr) for P in velo]
    write_poses(tmp_path / "poses" / "08.txt", np.stack(cam))
    rows = [f"P{i}: " + " ".join(["0"] * 12) for i in range(4)]
    (seq / "calib.txt").write_text("\n".join(rows + ["Tr: " + " ".join(f"{v:.12e}" for v in Tr[:3].ravel())]) + "\n")
    ds = get_dataset("kitti", tmp_path, sequences=["08"], refine_ground_truth=False)
    assert [ds.pair_id(i) for i in range(len(ds))] == ["08/0_14"]
    pair = ds[0]
    assert_gt_aligns(pair)
    assert pair.meta["distance"] < 10.0 and (pair.criteria.rte, pair.criteria.rre) == (2.0, 5.0)
    refined = get_dataset("kitti", tmp_path, sequences=["08"])[0]
    np.testing.assert_allclose(refined.T_gt, pair.T_gt, atol=1e-3)


def test_wod_reads_three_float_records(tmp_path):
    write_sequence(tmp_path / "sequences" / "seg1", line(12, 1.0), "scans", ".bin", "poses.txt", columns=3)
    ds = get_dataset("wod", tmp_path)
    assert [ds.pair_id(i) for i in range(len(ds))] == ["seg1/0_10"]
    assert_gt_aligns(ds[0])


def test_kaist_same_and_cross_sensor_pairs(tmp_path):
    write_sequence(tmp_path / "Aeva", line(12, 1.0), "velodyne", ".bin", "poses.txt")
    write_sequence(tmp_path / "Ouster", line(12, 1.0, y=0.2), "velodyne", ".bin", "poses.txt")
    ds = get_dataset("kaist", tmp_path)
    assert [ds.pair_id(i) for i in range(len(ds))] == ["Aeva/0_10", "Ouster/0_10"]
    het = get_dataset("kaist-hetero", tmp_path)
    assert [het.pair_id(i) for i in range(len(het))] == ["Aeva-Ouster/0_10"]
    assert_gt_aligns(het[0])


def test_tiers_sensors_and_hetero(tmp_path):
    for seq in ("tiers_indoor06", "tiers_indoor08", "tiers_indoor09", "tiers_indoor10", "tiers_indoor11"):
        for sensor, y in (("os0_128", 0.0), ("vlp16", 0.1)):
            write_sequence(tmp_path / seq / sensor, line(4, 0.9, y), "scans", ".pcd", "poses_kitti.txt")
    ds = get_dataset("tiers", tmp_path)
    assert len(ds) == 10 and ds.pair_id(0) == "tiers_indoor06/os0_128/0_2"  # 2 m rule: 1.8 m < 2 < 2.7 m
    assert_gt_aligns(ds[3])
    het = get_dataset("tiers-hetero", tmp_path, sequences=["tiers_indoor10"])
    assert [het.pair_id(i) for i in range(len(het))] == ["tiers_indoor10/os0_128-vlp16/0_2"]
    assert_gt_aligns(het[0])


def test_mit_and_oxford_pair_at_five_metres(tmp_path):
    write_sequence(tmp_path / "mit" / "acl_jackal", line(13, 1.0), "scans", ".pcd", "poses_kitti.txt")
    mit = get_dataset("mit", tmp_path / "mit")
    assert [mit.pair_id(i) for i in range(len(mit))] == ["acl_jackal/0_5", "acl_jackal/6_11"]
    assert_gt_aligns(mit[1])
    for seq in ("01_short_experiments", "05_quad_with_dynamics", "07_parkland_mound"):
        write_sequence(tmp_path / "ox" / seq, line(7, 1.0), "scans", ".pcd", "poses_kitti.txt")
    ox = get_dataset("oxford", tmp_path / "ox")
    assert len(ox) == 3 and ox.name == "oxford"
    assert_gt_aligns(ox[2])


def test_generic_folder_by_distance_or_listed_pairs(tmp_path):
    poses = line(7, 1.5)
    for k, T in enumerate(poses):
        write_point_cloud(tmp_path / "scans" / f"scan_{k}.npy", seen_from(T))
    write_poses(tmp_path / "poses.txt", np.stack(poses))
    ds = get_dataset("generic", tmp_path, min_distance=4.0, criteria={"rte": 0.5, "rre": 3.0})
    assert [ds.pair_id(i) for i in range(len(ds))] == ["0_2", "3_5"] and ds.criteria.rte == 0.5
    assert_gt_aligns(ds[1])
    (tmp_path / "pairs.txt").write_text("# i j\n0 6\n4 1\n")
    listed = get_dataset("generic", tmp_path, pairs_file="pairs.txt")
    assert [listed.pair_id(i) for i in range(len(listed))] == ["0_6", "4_1"]
    assert_gt_aligns(listed[1])
