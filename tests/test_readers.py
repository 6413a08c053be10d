"""Recording readers (scan folder, KITTI sequence, ROS 1 / ROS 2 bags), PointCloud2 decoding, and the pose and
pose-graph files the SLAM commands write (TUM read by evo, g2o read by GTSAM)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bufferx_o3d.pipelines.mapping import MapBuilder, merge_scans
from bufferx_o3d.pipelines.readers import (
    KittiSequence,
    RecordingError,
    RosBag,
    ScanFolder,
    Selection,
    open_recording,
)
from bufferx_o3d.pipelines.readers.rosbag import decode_pointcloud2
from bufferx_o3d.pipelines.sequence import (
    read_trajectory,
    read_tum,
    stamp_from_name,
    write_g2o,
    write_poses,
    write_tum,
)
from bufferx_o3d.transforms import make_transform, quaternion_from_rotation, rotation_from_quaternion

from conftest import rigid, shared_data


def field(name: str, offset: int, datatype: int = 7):
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=1)


def test_pointcloud2_decoding_handles_padding_byte_order_types_and_invalid_points() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2, 3, 3)) * 10  # an organized cloud: 2 rows of 3 points
    pts[0, 1] = np.nan  # no return (NaN)
    pts[1, 2] = 0.0  # no return (zeros, as Ouster drivers write)
    # big-endian float64 x y z after 4 bytes of something else, 40-byte points, rows padded to 128 bytes
    dtype = np.dtype({"names": list("xyz"), "formats": [">f8"] * 3, "offsets": [4, 12, 20], "itemsize": 40})
    data = np.zeros(2 * 128, dtype=np.uint8)
    for r in range(2):
        row = np.zeros(3, dtype=dtype)
        for k, n in enumerate("xyz"):
            row[n] = pts[r, :, k]
        data[r * 128 : r * 128 + 120] = np.frombuffer(row.tobytes(), dtype=np.uint8)
    msg = SimpleNamespace(
        fields=[field("x", 4, 8), field("y", 12, 8), field("z", 20, 8), field("ring", 28, 4)],
        is_bigendian=True,
        point_step=40,
        row_step=128,
        width=3,
        height=2,
        data=data,
    )
    out = decode_pointcloud2(msg)
    expected = pts.reshape(-1, 3)[[0, 2, 3, 4]]
    np.testing.assert_array_equal(out, expected)
    # int16 coordinates (a scaled driver format) come out as numbers too
    ints = np.array([[1, 2, 3], [4, 5, 6]], dtype="<i2")
    msg16 = SimpleNamespace(
        fields=[field("x", 0, 3), field("y", 2, 3), field("z", 4, 3)],
        is_bigendian=False,
        point_step=6,
        row_step=12,
        width=2,
        height=1,
        data=np.frombuffer(ints.tobytes(), dtype=np.uint8),
    )
    np.testing.assert_array_equal(decode_pointcloud2(msg16), ints.astype(float))
    with pytest.raises(ValueError, match=r"without field\(s\) z \(fields: x, y\)"):
        decode_pointcloud2(SimpleNamespace(**{**vars(msg16), "fields": msg16.fields[:2]}))
    with pytest.raises(ValueError, match="too short"):
        decode_pointcloud2(SimpleNamespace(**{**vars(msg16), "width": 5, "row_step": 30}))
    with pytest.raises(ValueError, match="outside point_step"):
        decode_pointcloud2(SimpleNamespace(**{**vars(msg16), "point_step": 4, "row_step": 8}))


@pytest.mark.parametrize("ros_version, storage, name", [(1, "sqlite3", "a.bag"), (2, "sqlite3", "b"), (2, "mcap", "c")])
def test_bags_round_trip_scans_and_stamps_and_select_frames(tmp_path, ros_version, storage, name) -> None:
    pytest.importorskip("rosbags")
    from bufferx_o3d.pipelines.readers.rosbag import write_rosbag

    rng = np.random.default_rng(1)
    scans = [rng.normal(size=(200 + k, 3)) * 5 for k in range(7)]
    stamps = [1_700_000_000.25 + 0.1 * k for k in range(7)]
    path = write_rosbag(tmp_path / name, scans, stamps, ros_version=ros_version, storage=storage)
    rec = open_recording(path)
    assert isinstance(rec, RosBag) and rec.topic == "/points" and len(rec) == 7 and rec.ros_version == ros_version
    frames = list(rec.frames(Selection(start=1, stride=2, count=2)))
    assert [f.index for f in frames] == [1, 3]
    for f in frames:
        np.testing.assert_allclose(f.points, scans[f.index], atol=1e-5)  # float32 on the wire
        assert abs(f.timestamp - stamps[f.index]) < 1e-6
    if path.is_dir():  # a bag folder holds no scan files
        with pytest.raises(RecordingError, match="no scan files"):
            open_recording(path, "folder")
    with pytest.raises(RecordingError, match="not a kitti recording"):
        open_recording(path, "kitti")


def test_scan_folder_streams_skips_unreadable_files_and_kitti_adds_times_and_calibrated_poses(tmp_path) -> None:
    rng = np.random.default_rng(2)
    seq = tmp_path / "sequences" / "07"
    velo = seq / "velodyne"
    velo.mkdir(parents=True)
    for k in range(5):
        pts = np.hstack([rng.normal(size=(100, 3)), np.zeros((100, 1))]).astype("<f4")
        pts.tofile(velo / f"{k:06d}.bin")
    (velo / "000002.bin").write_bytes(b"\x00" * 10)  # truncated
    folder = open_recording(seq, "folder")
    assert isinstance(folder, ScanFolder) and len(folder) == 5 and folder.ground_truth is None
    with pytest.warns(UserWarning, match="skipping unreadable scan .*000002.bin"):
        frames = list(folder.frames())
    assert [f.index for f in frames] == [0, 1, 3, 4] and all(f.timestamp is None for f in frames)

    # KITTI: times.txt and camera poses turned into LiDAR poses by calib.txt's Tr
    (seq / "times.txt").write_text("".join(f"{0.1 * k:.6e}\n" for k in range(5)))
    Tr = rigid(rng)
    P = [rigid(rng, 3.0) for _ in range(5)]
    write_poses(tmp_path / "poses" / "07.txt", P)  # KITTI's <root>/poses/<seq>.txt, beside <root>/sequences/
    (seq / "calib.txt").write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: " + " ".join(map(str, Tr[:3].ravel())))
    kitti = open_recording(seq)
    assert isinstance(kitti, KittiSequence) and "times, poses" in kitti.describe()
    np.testing.assert_allclose(kitti.ground_truth[3], P[3] @ Tr, atol=1e-6)
    with pytest.warns(UserWarning):
        assert [f.timestamp for f in kitti.frames(Selection(count=4))] == pytest.approx([0.0, 0.1, 0.3])
    (seq / "times.txt").write_text("0\n0.1\n0.2\n0.3\n0.25\n")  # a time that goes back: that scan is skipped
    with pytest.warns(UserWarning, match=r"skipping scan 000004.bin: its timestamp 0.250000 s is not after 000003.bin"):
        assert [f.index for f in open_recording(seq).frames()] == [0, 1, 3]  # 000002.bin: truncated
    (seq / "times.txt").write_text("0\n0.1\n")
    with pytest.raises(RecordingError, match="2 timestamps for 5 scans"):
        KittiSequence(seq)


def write_scans(folder: Path, names: list[str]) -> Path:
    """A scan per name, each telling its name by its size (``100 + k`` points for the ``k``-th name)."""
    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        np.save(folder / name, np.random.default_rng(k).normal(size=(100 + k, 3)))
    return folder


def test_a_folder_is_read_in_natural_order_and_frame_counters_are_no_times(tmp_path) -> None:
    names = [f"full{k}.npy" for k in range(13)]  # as shipped: full0 ... full12, text order full0 full1 full10 ...
    folder = write_scans(tmp_path / "shipped", names[::-1])
    frames = list(open_recording(folder).frames())
    assert [f.name for f in frames] == names
    assert [len(f.points) for f in frames] == [100 + 12 - k for k in range(13)]  # written in reverse
    counters = write_scans(tmp_path / "counters", [f"{k:06d}.npy" for k in range(3)] + ["1000.npy", "99.npy"])
    frames = list(open_recording(counters).frames())
    assert [f.name for f in frames] == ["000000.npy", "000001.npy", "000002.npy", "99.npy", "1000.npy"]
    assert all(f.timestamp is None for f in frames)  # numbers, but no dates: no timestamps


def test_file_names_that_are_times_give_the_scans_their_timestamps() -> None:
    assert stamp_from_name("1689012345.123456.pcd") == pytest.approx(1689012345.123456, abs=1e-6)
    assert stamp_from_name("12.500.ply") == 12.5  # a decimal point: seconds, whatever the origin
    assert stamp_from_name("1689012345.bin") == 1689012345.0
    assert stamp_from_name("1689012345123.bin") == pytest.approx(1689012345.123)  # ms
    assert stamp_from_name("1689012345123456.bin") == pytest.approx(1689012345.123456)  # us
    assert stamp_from_name("1689012345123456789.bin") == pytest.approx(1689012345.123456789, abs=1e-6)  # ns
    for counter in ("000001.bin", "1000.bin", "123456789.bin", "full12.pcd", "1.2.3.pcd", "-1.5.pcd", "scan.pcd"):
        assert stamp_from_name(counter) is None, counter


def test_a_folder_of_timestamped_files_is_read_in_time_order_and_bad_stamps_are_skipped(tmp_path) -> None:
    # seconds written as they come (no fixed width: .15 sorts after .1 and before .2 by time, not by text)
    names = ["1689012345.1.npy", "1689012345.15.npy", "1689012345.2.npy", "1689012346.npy"]
    bad = ["calibration.npy", "1689012345.10.npy"]  # no time; the same time as .1 again
    folder = write_scans(tmp_path / "timed", names[::-1] + bad)
    with pytest.warns(UserWarning) as caught:
        rec = open_recording(folder)
    frames = list(rec.frames())
    assert [f.name for f in frames] == names
    assert [f.timestamp for f in frames] == pytest.approx([1689012345.1, 1689012345.15, 1689012345.2, 1689012346])
    warned = " | ".join(str(w.message) for w in caught)
    assert "skipping scan" in warned and "calibration.npy: its name is no timestamp" in warned
    assert "1689012345.10.npy: its name gives the time 1689012345.100000 s of 1689012345.1.npy again" in warned
    ns = write_scans(tmp_path / "ns", [f"{1689012345_000000000 + k * 100_000_000}.npy" for k in range(3)])
    assert [f.timestamp for f in open_recording(ns).frames()] == pytest.approx(
        [1689012345.0, 1689012345.1, 1689012345.2]
    )


def test_a_bag_whose_stamps_go_back_skips_that_scan_with_a_warning(tmp_path) -> None:
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Writer

    from bufferx_o3d.pipelines.readers.rosbag import POINTCLOUD2, encode_pointcloud2, typestore_for

    store, path = typestore_for(2), tmp_path / "backwards"  # recorded in order, the sensor's stamps go back once
    with Writer(path, version=9) as w:
        c = w.add_connection("/points", POINTCLOUD2, typestore=store)
        for k, stamp in enumerate([1.0, 1.1, 1.2, 1.15, 1.3]):
            msg = encode_pointcloud2(np.random.default_rng(k).normal(size=(50, 3)), stamp, "lidar", store)
            w.write(c, 2_000_000_000 + k * 100_000_000, store.serialize_cdr(msg, POINTCLOUD2))
    with pytest.warns(UserWarning, match=r"skipping scan /points message 3: its timestamp 1.150000 s is not after"):
        frames = list(open_recording(path).frames())
    assert [f.index for f in frames] == [0, 1, 2, 4]


def test_selection_and_registry_refuse_what_they_cannot_do(tmp_path) -> None:
    assert list(Selection(2, 3, 2).indices(100)) == [2, 5] and list(Selection(5).indices(3)) == []
    for bad in ({"start": -1}, {"stride": 0}, {"count": 0}):
        with pytest.raises(ValueError):
            Selection(**bad)
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(RecordingError, match="not a recording"):
        open_recording(tmp_path / "notes.txt")
    with pytest.raises(RecordingError, match="unknown format 'pcap'"):
        open_recording(tmp_path, "pcap")
    with pytest.raises(FileNotFoundError):
        open_recording(tmp_path / "nothing")
    (tmp_path / "broken.bag").write_bytes(b"#ROSBAG V2.0\ngarbage")
    with pytest.raises(RecordingError, match="not a readable ROS bag"):
        open_recording(tmp_path / "broken.bag")


def test_tum_files_round_trip_and_evo_reads_them(tmp_path) -> None:
    rng = np.random.default_rng(3)
    poses = [rigid(rng, 5.0) for _ in range(6)]
    stamps = 1_700_000_000.0 + 0.1 * np.arange(6)
    path = write_tum(tmp_path / "traj.txt", stamps, poses)
    t, back = read_tum(path)
    np.testing.assert_allclose(t, stamps, atol=1e-6)
    for a, b in zip(poses, back):
        np.testing.assert_allclose(a, b, atol=1e-8)
    assert read_trajectory(path)[0] is not None
    write_poses(tmp_path / "kitti.txt", poses)
    stamps_k, poses_k = read_trajectory(tmp_path / "kitti.txt")
    assert stamps_k is None and np.allclose(poses_k[2], poses[2], atol=1e-8)
    evo = pytest.importorskip("evo.tools.file_interface")
    traj = evo.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(traj.poses_se3[4], poses[4], atol=1e-8)
    np.testing.assert_allclose(traj.timestamps, stamps, atol=1e-6)
    (tmp_path / "bad.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="bad.txt:1: a TUM pose is 8 finite numbers"):
        read_tum(tmp_path / "bad.txt")


def test_quaternions_round_trip() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        R = rigid(rng)[:3, :3]
        np.testing.assert_allclose(rotation_from_quaternion(quaternion_from_rotation(R)), R, atol=1e-12)
    with pytest.raises(ValueError, match="no direction"):
        rotation_from_quaternion([0, 0, 0, 0])


def test_g2o_export_is_read_by_gtsam_with_the_same_poses_and_information(tmp_path) -> None:
    gtsam = pytest.importorskip("gtsam")
    rng = np.random.default_rng(5)
    poses = {k: rigid(rng, 4.0) for k in range(4)}
    info = np.diag([100.0, 200.0, 300.0, 1.0, 2.0, 3.0])  # rotation first, as the pose graph holds it
    T01 = np.linalg.inv(poses[0]) @ poses[1]
    path = write_g2o(tmp_path / "g.g2o", poses, [(0, 1, T01, info), (1, 3, make_transform(t=[1, 0, 0]), info)])
    graph, values = gtsam.readG2o(str(path), True)
    assert values.size() == 4 and graph.size() == 2
    np.testing.assert_allclose(values.atPose3(2).matrix(), poses[2], atol=1e-8)
    factor = graph.at(0)
    np.testing.assert_allclose(factor.measured().matrix(), T01, atol=1e-8)
    # GTSAM's noise model (rotation first) gives back the information we wrote
    np.testing.assert_allclose(factor.noiseModel().information(), info, rtol=1e-6)


def test_map_builder_keeps_a_point_budget_and_merges_like_merge_scans() -> None:
    rng = np.random.default_rng(6)
    scans = [rng.uniform(-10, 10, size=(20_000, 3)) for _ in range(4)]
    poses = [make_transform(t=[5.0 * k, 0, 0]) for k in range(4)]
    merged = merge_scans(scans, poses, 0.5)
    builder = MapBuilder(0.5)
    for s, T in zip(scans, poses):
        builder.add(s, T)
    assert abs(len(builder.points()) - len(merged)) < 0.05 * len(merged)
    small = MapBuilder(0.5, max_points=5000)
    for s, T in zip(scans, poses):
        small.add(s, T)
    pts = small.points()
    assert len(pts) <= 5000 and small.voxel_size >= 1.0
    assert pts[:, 0].max() - pts[:, 0].min() > 30  # the whole area (x from -10 to 25), coarser


def test_folder_reader_needs_scans(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no scan files"):
        open_recording(tmp_path)


def test_a_bag_without_rosbags_installed_names_the_extra(tmp_path: Path, monkeypatch) -> None:
    import sys

    (tmp_path / "drive.bag").write_bytes(b"#ROSBAG V2.0\n")
    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")] + ["rosbags"]:
        monkeypatch.setitem(sys.modules, name, None)  # as if the package were not installed
    with pytest.raises(ImportError, match=r"needs rosbags, an optional dependency: pip install 'bufferx-o3d\[ros\]'"):
        open_recording(tmp_path / "drive.bag")


def test_a_bag_with_per_point_times_gives_each_scan_its_times() -> None:
    """The real Luminar bag's points carry time_sec / time_nsec: each frame has one time a point, spanning one sweep
    (10 Hz: under 0.1 s); the SICK bag's planar scans have no time field."""
    from bufferx_o3d.pipelines.readers import open_recording

    frames = list(open_recording(shared_data("bags", "luminar_truck_lz4.bag")).frames())
    assert len(frames) == 5
    for frame in frames:
        assert frame.times is not None and len(frame.times) == len(frame.points)
        assert 0.04 < frame.times.max() - frame.times.min() < 0.1
    planar = next(iter(open_recording(shared_data("bags", "sick_lms1xx_radar_bz2.bag"), topic="/cloud").frames()))
    assert planar.times is None


def test_the_map_merges_its_scans_as_one_downsampling_with_one_copy_of_the_points() -> None:
    """MapBuilder's merge gives the points of one voxel downsampling of all its (downsampled, moved) scans, in the
    same order, summed in numpy by voxel (``voxel_down(..., voxel_order=True)``), so that tracemalloc sees all it
    allocates: one copy of the points beside the parts it holds (their concatenation), the voxel keys, their order
    and the centroids, 3.7x the parts here (88 bytes a point, where Open3D's hash map took ~240 unseen)."""
    import tracemalloc

    from bufferx_o3d.sampling import voxel_down
    from bufferx_o3d.transforms import transform_points

    rng = np.random.default_rng(3)
    scans = [rng.uniform(-10, 10, size=(40_000, 3)) for _ in range(4)]
    poses = [make_transform(t=[3.0 * k, 0, 0]) for k in range(4)]
    voxel = 0.05  # finer than the points' spacing: the map keeps most of them
    builder = MapBuilder(voxel)
    for s, T in zip(scans, poses):
        builder.add(s, T)  # 160,000 points: under the 200,000 that start a merge
    held = builder._size * 3 * 8
    tracemalloc.start()
    try:
        points = builder.points()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    parts = [transform_points(T, voxel_down(s, voxel, voxel_order=True)) for s, T in zip(scans, poses)]
    expected = voxel_down(np.concatenate(parts), voxel, voxel_order=True)
    assert np.array_equal(points, expected)
    assert peak < 7.5 * held
    again = builder.points()  # merging the merged map again leaves the array it gave out as it was
    assert np.array_equal(points, expected) and len(again) == len(points)


def test_slam_lets_each_keyframe_go_once_it_is_in_the_map(tmp_path: Path) -> None:
    """The map is the keyframes' last reader: SlamRun's map step empties LoopClosingSLAM.keyframes as it adds them
    (the scans were 180 MB of an OS0-128 walk's peak) and builds the same map as from all of them at once."""
    from bufferx_o3d.pipelines.slam import LoopClosingSLAM, SLAMConfig
    from bufferx_o3d.pipelines.slam_run import SlamRun

    class Straight:
        """Odometry of a sensor moving 0.5 m a scan along x."""

        def __init__(self) -> None:
            self.k = 0

        def register(self, scan):
            self.k += 1
            return make_transform(t=[0.5 * (self.k - 1), 0, 0])

    rng = np.random.default_rng(4)
    scans = [rng.uniform(-8, 8, size=(3000, 3)) for _ in range(5)]
    config = SLAMConfig(query_every=1000)  # no closure search: no registration
    slam = LoopClosingSLAM(lambda s, t: None, config, odometry=Straight())
    for s in scans:
        slam.add_scan(s)
    run = SlamRun(SimpleNamespace(out=tmp_path, progress=False, map_voxel=None, map_points=2_000_000), None, [])
    run.slam = slam
    run._build_map()
    assert slam.keyframes == {} and run.keyframe_count == 5
    expected = merge_scans([s.astype(np.float32) for s in scans], slam.poses, slam.scale.voxel_size / 4)
    assert np.array_equal(run.map_points, expected)


def test_freed_memory_goes_back_to_the_system_where_the_c_library_can() -> None:
    import platform

    from bufferx_o3d.pipelines.runs import release_freed_memory

    assert release_freed_memory() is (platform.libc_ver()[0] == "glibc")


def _write_timed_scan(path: Path, points: np.ndarray, fields: dict, ascii: bool = False, compressed: bool = False):
    import open3d as o3d

    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(points.astype(np.float32)))
    for name, values in fields.items():
        if path.suffix == ".ply" and values.dtype == np.uint32:  # Open3D writes no uint32 PLY property
            values = values.astype(np.int32)
        cloud.point[name] = o3d.core.Tensor(values.reshape(-1, 1))
    assert o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=ascii, compressed=compressed)


@pytest.mark.parametrize("suffix, ascii, compressed", [(".pcd", False, False), (".pcd", False, True),
                                                       (".pcd", True, False), (".ply", False, False)])  # fmt: skip
def test_a_scan_file_with_per_point_times_gives_each_point_its_time(tmp_path, suffix, ascii, compressed) -> None:
    """As KISS-ICP's generic reader deskews with: Ouster's t (ns, uint32), Velodyne's time (s), Luminar's
    time_sec + time_nsec; a point with a NaN coordinate is dropped with its time; a scan without a time field has
    none, and a folder's frames carry them."""
    from bufferx_o3d.io import read_point_cloud, read_timed_point_cloud

    rng = np.random.default_rng(0)
    pts = rng.uniform(-10, 10, (500, 3))
    pts[7] = np.nan
    ns = np.arange(500, dtype=np.uint32) * 200_000  # 0.1 s sweep
    cases = {
        "ouster": ({"t": ns, "intensity": rng.random(500).astype(np.float32)}, ns.astype(np.float64)),
        "velodyne": ({"time": (ns * 1e-9).astype(np.float32)}, (ns * 1e-9).astype(np.float32).astype(np.float64)),
        "luminar": (
            {"time_sec": np.full(500, 1700, np.uint32), "time_nsec": ns},
            1700 + 1e-9 * ns.astype(np.float64),
        ),
    }
    keep = np.isfinite(pts).all(axis=1)
    for name, (fields, expected) in cases.items():
        path = tmp_path / f"{name}{suffix}"
        _write_timed_scan(path, pts, fields, ascii, compressed)
        points, times = read_timed_point_cloud(path)
        assert np.allclose(points, pts[keep].astype(np.float32), atol=1e-5) and len(points) == 499
        assert times is not None and np.allclose(times, expected[keep], rtol=1e-6, atol=1e-9), name
        assert np.allclose(points, read_point_cloud(path), atol=1e-5)  # ASCII: float32 here, float64 there
    plain = tmp_path / f"plain{suffix}"
    _write_timed_scan(plain, pts, {"intensity": rng.random(500).astype(np.float32)}, ascii, compressed)
    points, times = read_timed_point_cloud(plain)
    assert times is None and len(points) == 499
    folder = tmp_path / "scans"
    folder.mkdir()
    for k in range(3):
        _write_timed_scan(folder / f"full{k}{suffix}", pts + k, {"t": ns}, ascii, compressed)
    frames = list(ScanFolder(folder).frames())
    assert len(frames) == 3 and all(f.times is not None and np.allclose(f.times, ns[keep]) for f in frames)
