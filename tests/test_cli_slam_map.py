"""`bufferx slam` and `bufferx map` end to end on simulated drives written as real ROS 1 and ROS 2 bags, a scan folder
and a KITTI-layout sequence: trajectories read back with evo and checked against the simulator's ground truth,
pictures, maps and pose graphs opened by the tools that read them, a stopped run resumed, and bad input refused
with one line and exit code 2."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("kiss_icp")
pytest.importorskip("gtsam")
evo_file_interface = pytest.importorskip("evo.tools.file_interface")

from typer.testing import CliRunner  # noqa: E402

from bufferx_o3d.cli import app  # noqa: E402
from bufferx_o3d.pipelines.readers.rosbag import POINTCLOUD2, encode_pointcloud2, typestore_for, write_rosbag  # noqa: E402
from bufferx_o3d.pipelines.sequence import write_tum  # noqa: E402
from bufferx_o3d.weights import bundled_weights_available  # noqa: E402

pytestmark = pytest.mark.skipif(not bundled_weights_available(), reason="needs the bundled BUFFER-X weights")

FRAMES = 14
RATE = 10.0
# closures on a 14-scan drive: scans 6+ back along the path, a search every 4th scan
SLAM_CONFIG = {"query_every": 4, "query_spacing": 0, "loop_closure": {"min_frame_gap": 6, "min_travel_factor": 0}}
MAP_CONFIG = {"multi_session": {"max_verifications": 4}}


def stamps(session: int) -> list[float]:
    return [1_700_000_000.0 + 100.0 * session + k / RATE for k in range(FRAMES)]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Tuning seed 2: S0 (VLP-16) and S1 (OS0-128, a lap later and 6 scans on) share 8 places; S2 (OS1-64) is another
    scene (seed 502). Written as a ROS 2 bag (sqlite3), a ROS 1 bag, a scan folder, a KITTI sequence (S0), a ROS 2
    mcap bag (S1) and a KITTI sequence (S2), with ground truth as TUM files in one world frame per scene."""
    from bufferx_o3d.pipelines.simulation import simulate_drives
    from bufferx_o3d.sampling import voxel_down
    from bufferx_o3d.sim.export import export_kitti
    from bufferx_o3d.sim.pairs import ScanSequence

    root = tmp_path_factory.mktemp("recordings")
    same = simulate_drives("kitti-like", [("vlp16", 0, 0, FRAMES), ("os0_128", 1, 6, FRAMES)], seed=2)
    other = simulate_drives("kitti-like", [("os1_64", 0, 0, FRAMES)], seed=502)
    drives = [([voxel_down(s, 0.15) for s in d.scans], d.poses) for d in same + other]  # thinned for a quick test
    (scans0, poses0), (scans1, poses1), (scans2, poses2) = drives
    paths = {
        "ros2": write_rosbag(root / "s0_ros2", scans0, stamps(0)),
        "ros1": write_rosbag(root / "s0.bag", scans0, stamps(0), ros_version=1),
        "mcap": write_rosbag(root / "s1_mcap", scans1, stamps(1), storage="mcap"),
        "kitti": export_kitti(ScanSequence(scans0, poses0), root / "s0_kitti"),
        "kitti2": export_kitti(ScanSequence(scans2, poses2), root / "s2_kitti"),
    }
    folder = root / "s0_folder"
    folder.mkdir()
    for k, scan in enumerate(scans0):
        np.save(folder / f"{k:04d}.npy", scan)
    (folder / "0007.npy").write_bytes(b"not a numpy file")  # one damaged scan in the middle
    paths["folder"] = folder
    for s, poses in enumerate((poses0, poses1)):
        write_tum(root / f"gt{s}.txt", stamps(s), poses)
    write_tum(root / "gt2.txt", [k / RATE for k in range(FRAMES)], poses2)  # the KITTI sequence's times.txt
    for name, cfg in (("slam.json", SLAM_CONFIG), ("map.json", MAP_CONFIG)):
        (root / name).write_text(json.dumps(cfg))
    return {"root": root, "paths": paths, "gt": [poses0, poses1, poses2]}


def run(*args: str):
    return CliRunner().invoke(app, [str(a) for a in args])


def slam_args(data, key: str, out: Path, *more: str) -> list:
    return ["slam", data["paths"][key], "--out", out, "--preset", "fast", "--no-progress",
            "--config", data["root"] / "slam.json", *more]  # fmt: skip


def evo_ate(tum: Path, gt: Path, align: bool = True) -> float:
    """ATE RMSE (m) of a TUM file against a TUM ground truth, as ``evo_ape tum gt est [-a]`` computes it."""
    from evo.core import metrics, sync
    from evo.main_ape import ape

    ref = evo_file_interface.read_tum_trajectory_file(str(gt))
    est = evo_file_interface.read_tum_trajectory_file(str(tum))
    ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    assert est.num_poses == FRAMES  # every scan has its pose: none dropped, none without a ground-truth match
    result = ape(ref, est, metrics.PoseRelation.translation_part, align=align)
    return float(result.stats["rmse"])


def assert_picture(path: Path) -> None:
    from matplotlib.image import imread

    img = imread(path)[..., :3]
    assert img.shape[0] > 300 and img.shape[1] > 300
    inked = (img.mean(axis=2) < 0.9).mean()  # share of pixels that are not (near) white
    assert 0.01 < inked < 0.9, inked
    assert img.std() > 0.05


def assert_map(path: Path) -> None:
    import open3d as o3d

    pcd = o3d.io.read_point_cloud(str(path))
    assert len(pcd.points) > 5000
    extent = np.asarray(pcd.get_max_bound()) - np.asarray(pcd.get_min_bound())
    assert extent[:2].min() > 20  # a street, not one scan's worth of points at the origin


def test_slam_on_a_ros2_bag_writes_what_evo_open3d_and_gtsam_read_and_resumes(data, tmp_path) -> None:
    import gtsam
    import open3d as o3d

    out = tmp_path / "slam"
    r = run(*slam_args(data, "ros2", out, "--gt", data["root"] / "gt0.txt"))
    assert r.exit_code == 0, r.output
    uninterrupted = np.loadtxt(out / "odometry_kitti.txt")
    assert "ATE against ground truth" in r.stdout and "loop closures: 2 proposed, 2 accepted" in r.stdout
    for stem in ("odometry", "poses"):  # the scans' own timestamps; ~5 cm on 14 m
        assert evo_ate(out / f"{stem}_tum.txt", data["root"] / "gt0.txt") < 0.3
    stamps_written = np.loadtxt(out / "poses_tum.txt")[:, 0]
    np.testing.assert_allclose(stamps_written, stamps(0), atol=1e-6)
    kitti = np.loadtxt(out / "poses_kitti.txt")
    assert kitti.shape == (FRAMES, 12)
    assert_picture(out / "map.png")
    assert_map(out / "map.ply")
    graph = o3d.io.read_pose_graph(str(out / "pose_graph.json"))
    assert len(graph.nodes) == FRAMES and len(graph.edges) == FRAMES - 1 + 2
    factors, values = gtsam.readG2o(str(out / "pose_graph.g2o"), True)
    assert values.size() == FRAMES and factors.size() == FRAMES - 1 + 2
    np.testing.assert_allclose(values.atPose3(FRAMES - 1).translation(), kitti[-1].reshape(3, 4)[:, 3], atol=1e-6)
    closures = (out / "closures.txt").read_text().splitlines()
    assert len(closures) == 3 and all("\t1\t" in line for line in closures[1:])
    assert not list(out.glob(".partial-*"))

    # Run again: odometry and registrations come from the cache, the results are the same.
    r = run(*slam_args(data, "ros2", out))
    assert r.exit_code == 0, r.output
    assert "odometry of 14 scans and 2 registrations reused" in r.stdout
    np.testing.assert_allclose(np.loadtxt(out / "poses_kitti.txt"), kitti, atol=1e-9)
    assert "ATE" not in r.stdout  # no ground truth this time

    settings = json.loads((out / "settings.json").read_text())
    assert settings["kiss_icp"]["data"]["max_range"] > 10 and settings["slam"]["query_every"] == 4
    assert settings["registration"]["precision"] in ("fp32", "bf16") and len(settings["registration"]["weights"]) == 64
    # the closures check free space, so their registration skips the repetition check (docs/slam-cli.md)
    assert settings["slam"]["loop_closure"]["max_free_space_violation"] == 0.015
    assert "SlamRun" not in settings["options"] and settings["options"]["preset"] == "fast"
    assert settings["registration"]["config"]["ambiguity"]["min_repetition_margin"] == 0

    # Stopped while writing scan 8's odometry, inside its last number: 13 fields, but no whole row. The run replays
    # the 8 whole rows and continues with KISS-ICP, with the settings of the first scan (not of scan 8).
    cache = out / ".cache" / "odometry.txt"
    lines = cache.read_text().splitlines(keepends=True)
    cut = lines[1 + 8].rstrip("\n")[:-4]
    assert len(cut.split()) == 13
    cache.write_text("".join(lines[: 1 + 8]) + cut)
    r = run(*slam_args(data, "ros2", out))
    assert r.exit_code == 0, r.output
    assert "odometry of 8 scans" in r.stdout
    assert json.loads((out / "settings.json").read_text())["kiss_icp"] == settings["kiss_icp"]
    resumed = np.loadtxt(out / "odometry_kitti.txt")
    assert resumed.shape == (FRAMES, 12)
    np.testing.assert_allclose(resumed[:8], uninterrupted[:8], rtol=0, atol=1e-9)  # replayed as computed
    # KISS-ICP restarted at scan 8 with its map rebuilt from that scan alone: close to the uninterrupted run
    drift = np.abs(resumed[8:, [3, 7, 11]] - uninterrupted[8:, [3, 7, 11]]).max()
    print(f"resumed odometry: {drift:.4f} m from the uninterrupted run's")
    assert drift < 0.1  # 0.052 m when this test was written
    assert len(cache.read_text().splitlines()) == 1 + FRAMES

    # --no-resume: nothing is reused, neither odometry nor registrations nor descriptors.
    planted = out / ".cache" / "descriptors" / "left-by-an-earlier-run.npy"
    planted.parent.mkdir(parents=True, exist_ok=True)
    np.save(planted, np.zeros(3))
    r = run(*slam_args(data, "ros2", out, "--no-resume"))
    assert r.exit_code == 0, r.output
    assert "reused" not in r.stdout and not planted.exists()
    np.testing.assert_allclose(np.loadtxt(out / "odometry_kitti.txt"), uninterrupted, rtol=0, atol=1e-6)


def test_slam_keeps_every_third_scan_as_a_closure_target_and_map_scan_and_poses_every_scan(data, tmp_path) -> None:
    out = tmp_path / "keyframes"
    r = run(*slam_args(data, "ros2", out, "--keyframe-every", "3", "--gt", data["root"] / "gt0.txt"))
    assert r.exit_code == 0, r.output
    assert "from 5 keyframes" in r.stdout  # scans 0, 3, 6, 9 and 12 of 14
    assert np.loadtxt(out / "poses_kitti.txt").shape == (FRAMES, 12)
    assert evo_ate(out / "poses_tum.txt", data["root"] / "gt0.txt") < 0.3
    rows = [line.split("\t") for line in (out / "closures.txt").read_text().splitlines()[1:]]
    assert rows and all(int(row[0]) % 3 == 0 for row in rows)  # every closure's target is a keyframe
    assert any(row[4] == "1" for row in rows)  # and the loop still closes
    assert_map(out / "map.ply")


def test_slam_on_a_ros1_bag_a_kitti_sequence_and_a_scan_folder(data, tmp_path) -> None:
    r = run(*slam_args(data, "ros1", tmp_path / "ros1", "--query-every", "100"))
    assert r.exit_code == 0, r.output
    assert "ROS 1 bag" in r.stdout and "loop closures: 0 proposed" in r.stdout
    assert evo_ate(tmp_path / "ros1" / "poses_tum.txt", data["root"] / "gt0.txt") < 0.3

    # The KITTI sequence brings its times and poses: the summary gives the error without --gt.
    r = run(*slam_args(data, "kitti", tmp_path / "kitti", "--query-every", "100", "--stride", "2"))
    assert r.exit_code == 0, r.output
    assert "KITTI sequence" in r.stdout and "used 7 scans" in r.stdout
    ate = float(r.stdout.split("odometry ")[1].split(" m")[0])
    assert ate < 0.3
    tum = np.loadtxt(tmp_path / "kitti" / "poses_tum.txt")
    np.testing.assert_allclose(tum[:, 0], np.arange(0, FRAMES, 2) / RATE, atol=1e-6)  # times.txt

    # A folder with one damaged scan: skipped, named, the rest mapped; no timestamps, so TUM gives indices.
    r = run(*slam_args(data, "folder", tmp_path / "folder", "--query-every", "100", "--frames", "10"))
    assert r.exit_code == 0, r.output
    # one line (whatever the console's width), naming the file once and why it cannot be read
    (warned,) = [line for line in r.stderr.splitlines() if "0007.npy" in line]
    assert warned.startswith("warning: skipping unreadable scan") and warned.count("0007.npy") == 1, r.stderr
    assert "used 9 scans" in r.stdout and "skipped 1" in r.stdout
    tum = np.loadtxt(tmp_path / "folder" / "poses_tum.txt")
    assert tum[:, 0].tolist() == [0, 1, 2, 3, 4, 5, 6, 8, 9]
    assert "0007.npy" in (tmp_path / "folder" / "summary.txt").read_text()
    assert_picture(tmp_path / "folder" / "map.png")


def test_map_merges_a_ros1_bag_and_an_mcap_bag_and_leaves_out_a_kitti_sequence_of_elsewhere(data, tmp_path) -> None:
    out = tmp_path / "map"
    p, root = data["paths"], data["root"]
    gts = [root / f"gt{s}.txt" for s in range(3)]
    r = run("map", p["ros1"], p["mcap"], p["kitti2"], "--out", out, "--preset", "fast", "--descriptor",
            "scan_context", "--config", root / "map.json", "--no-progress",
            *[x for g in gts for x in ("--gt", g)])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "session 1: " in r.stdout and "aligned" in r.stdout
    assert "session 2 left out: it matches no other session" in r.stdout
    assert "merged map: ATE" in r.stdout
    assert sorted(x.name for x in out.glob("session_*_tum.txt")) == ["session_0_tum.txt", "session_1_tum.txt"]
    # Both sessions in the first one's frame: S1's ground truth moved into S0's first-scan frame, no alignment.
    gt0, gt1 = data["gt"][0], data["gt"][1]
    in_map = tmp_path / "gt1_in_map.txt"
    write_tum(in_map, stamps(1), [np.linalg.inv(gt0[0]) @ T for T in gt1])
    assert evo_ate(out / "session_1_tum.txt", in_map, align=False) < 0.5
    assert evo_ate(out / "session_0_tum.txt", root / "gt0.txt") < 0.3
    assert_picture(out / "map.png")
    assert_map(out / "map.ply")
    closures = (out / "closures.txt").read_text()
    assert "\t1\t1\t" in closures  # accepted and in the consensus

    # The same map with the closures verified by a Ray worker: the same closures and decisions, the same poses.
    if importlib.util.find_spec("ray") is not None:
        on_ray = tmp_path / "ray"
        r = run("map", p["ros1"], p["mcap"], p["kitti2"], "--out", on_ray, "--preset", "fast", "--descriptor",
                "scan_context", "--config", root / "map.json", "--no-progress", "--engine", "ray", "--workers", "1")  # fmt: skip
        assert r.exit_code == 0, r.output
        assert "verified (ray)" in r.stdout and "session 2 left out" in r.stdout
        rows = [[line.split("\t") for line in (d / "closures.txt").read_text().splitlines()] for d in (out, on_ray)]
        assert len(rows[0]) == len(rows[1]) > 1
        for x, y in zip(*rows):  # fitness (column 5) to its printed rounding, every other column exactly
            assert x[:5] + x[6:] == y[:5] + y[6:] and (x[0].startswith("#") or abs(float(x[5]) - float(y[5])) <= 1e-4)
        np.testing.assert_allclose(
            np.loadtxt(on_ray / "session_1_tum.txt"), np.loadtxt(out / "session_1_tum.txt"), rtol=0, atol=1e-5
        )

    # Only the first session and one of elsewhere: nothing joins the map, exit code 1, the first session alone.
    alone = tmp_path / "alone"
    r = run("map", p["ros1"], p["kitti2"], "--out", alone, "--method", "fpfh", "--descriptor", "scan_context",
            "--budget", "2", "--no-progress")  # fmt: skip
    assert r.exit_code == 1, r.output
    assert "no session could be added to the first one's map" in r.stderr
    assert (alone / "session_0_tum.txt").is_file() and not (alone / "session_1_tum.txt").exists()


def test_bad_input_exits_2_with_one_line_and_writes_no_result(data, tmp_path) -> None:
    from rosbags.rosbag2 import Writer

    store = typestore_for(2)
    no_clouds = tmp_path / "chatter"
    with Writer(no_clouds, version=9) as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        w.write(c, 1, store.serialize_cdr(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    two = tmp_path / "two_topics"
    with Writer(two, version=9) as w:
        for topic in ("/front", "/rear"):
            c = w.add_connection(topic, POINTCLOUD2, typestore=store)
            for k in range(3):
                msg = encode_pointcloud2(np.random.default_rng(k).random((50, 3)), 1.0 + k, "lidar", store)
                w.write(c, k + 1, store.serialize_cdr(msg, POINTCLOUD2))
    (tmp_path / "empty").mkdir()
    out = tmp_path / "out"
    cases = [
        (["slam", no_clouds], "no sensor_msgs/msg/PointCloud2 topic; the bag has: /chatter (std_msgs/msg/String"),
        (
            ["slam", two],
            "several point cloud topics (/front (3 messages), /rear (3 messages)); choose one with --topic",
        ),
        (["slam", two, "--topic", "/side"], "no topic /side"),
        (["slam", tmp_path / "empty"], "no scan files"),
        (["slam", tmp_path / "missing"], "recording not found"),
        (["slam", data["paths"]["folder"], "--topic", "/points"], "--topic /points is for ROS bags"),
        (["slam", data["paths"]["ros2"], "--preset", "quick"], "--preset 'quick': choose accurate, balanced"),
        (["slam", data["paths"]["ros2"], "--config", tmp_path / "nope.json"], "config file not found"),
        (
            ["slam", data["paths"]["ros2"], "--voxel-size", "0"],
            "odometry settings: --voxel-size: Input should be greater",
        ),
        (["slam", data["paths"]["ros2"], "--scan-period", "0"], "--scan-period: Input should be greater than 0"),
        (["map", data["paths"]["ros2"]], "needs two or more sessions, got 1"),
        (["map", data["paths"]["ros2"], data["paths"]["mcap"], "--gt", data["root"] / "gt0.txt"], "once per session"),
        (["map", data["paths"]["ros2"], data["paths"]["mcap"], "--engine", "spark"], "--engine 'spark'"),
    ]
    for args, message in cases:
        r = run(*args, "--out", out, "--no-progress")
        lines = r.stderr.strip().splitlines()
        assert r.exit_code == 2, (args, r.output)
        assert lines[-1].startswith("error: ") and message in lines[-1], (args, r.stderr)
        assert not [x for x in out.glob("*") if x.name != ".cache"], (args, list(out.iterdir()))
    shutil.rmtree(out, ignore_errors=True)


def test_ground_truth_is_checked_before_any_work(data, tmp_path) -> None:
    root, p = data["root"], data["paths"]
    write_tum(tmp_path / "short.txt", stamps(0)[:5], data["gt"][0][:5])
    np.savetxt(tmp_path / "kitti_rows.txt", np.array([T[:3].ravel() for T in data["gt"][0][:5]]))
    (tmp_path / "words.txt").write_text("this is not a trajectory\n")
    cases = [
        (["slam", p["ros2"], "--gt", root / "gt0.tx"], "--gt", "gt0.tx: file not found"),  # a typo
        (["slam", p["folder"], "--gt", tmp_path / "kitti_rows.txt"], "5 poses, but scan 13 is used"),
        (["slam", p["kitti2"], "--gt", tmp_path / "short.txt"], "no ground-truth pose near scan 0 at 0.000000 s"),
        (["slam", p["kitti2"], "--gt", tmp_path / "words.txt"], "not a KITTI or TUM trajectory"),
        (["map", p["kitti"], p["kitti2"], "--gt", root / "gt2.txt", "--gt", tmp_path / "short.txt"], "no ground"),
    ]
    for args, *messages in cases:
        out = tmp_path / "out"
        r = run(*args, "--out", out, "--no-progress", "--method", "fpfh")
        assert r.exit_code == 2, (args, r.output)
        assert all(m in r.stderr.strip().splitlines()[-1] for m in messages), (args, r.stderr)
        assert not out.exists(), (args, list(out.rglob("*")))  # refused before odometry wrote its cache


def test_an_internal_error_says_so_with_a_traceback_hint_and_exit_code_3(data, tmp_path, monkeypatch) -> None:
    from bufferx_o3d.pipelines.slam import LoopClosingSLAM

    def broken(self, scan, times=None, stamp=None):
        raise ValueError("a bug deep inside")  # a ValueError, but not bad input

    monkeypatch.setattr(LoopClosingSLAM, "add_scan", broken)
    args = ["slam", data["paths"]["ros2"], "--out", tmp_path / "out", "--method", "fpfh", "--no-progress"]
    r = run(*args)
    assert r.exit_code == 3, r.output
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: internal error: ValueError: a bug deep inside") and "BUFFERX_TRACEBACK=1" in last
    monkeypatch.setenv("BUFFERX_TRACEBACK", "1")
    r = run(*args)
    assert isinstance(r.exception, ValueError) and "a bug deep inside" in str(r.exception)


def test_a_second_run_on_the_same_out_is_refused(data, tmp_path) -> None:
    import fcntl

    out = tmp_path / "busy"
    (out / ".cache").mkdir(parents=True)
    with open(out / ".cache" / "lock", "w") as held:  # another run holds OUT
        held.write("4242\n")
        held.flush()
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        r = run("slam", data["paths"]["ros2"], "--out", out, "--method", "fpfh", "--no-progress")
    assert r.exit_code == 2, r.output
    assert "is in use by another bufferx run (process 4242)" in r.stderr
    assert sorted(x.name for x in (out / ".cache").iterdir()) == ["lock"]  # nothing written


def test_help_documents_every_option() -> None:
    import typer
    import typer.main

    from bufferx_o3d.pipelines.commands import map_recordings, slam

    for name, func in (("slam", slam), ("map", map_recordings)):
        single = typer.Typer(add_completion=False)
        single.command(name)(func)
        command = typer.main.get_command(single)
        r = run(name, "--help")
        assert r.exit_code == 0, r.output
        for param in command.params:
            if param.param_type_name == "option":
                assert param.help, f"{name} {param.opts[0]}: no help"
                assert param.opts[0] in r.stdout, f"{name} --help does not show {param.opts[0]}"
            else:
                assert param.name in r.stdout and param.help


def test_map_deskews_each_sessions_keyframes_by_their_point_times(tmp_path) -> None:
    """Two sessions of the same bent PCD scans (a 0.1 s sweep, scans 0.5 s apart, turns of 50 deg a scan): each
    session's summary says how its scans were deskewed and repaired, and the merged map is built from deskewed
    keyframes: 0.5 % of its points lie more than 0.15 m from the true surfaces (measured), where the bent scans
    placed at their true poses put 15.6 % there."""
    from bufferx_o3d.io import read_point_cloud, write_point_cloud
    from bufferx_o3d.pipelines.simulation import simulate_handheld, sweep_skewed
    from bufferx_o3d.sampling import nearest_neighbours
    from bufferx_o3d.transforms import inverse, transform_points

    drive = simulate_handheld("vlp16", frames=12, seed=0)
    bent = sweep_skewed(drive, 0.2)
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        for k, (pts, t) in enumerate(bent):
            write_point_cloud(tmp_path / name / f"{1.7e9 + 0.5 * k:.6f}.pcd", pts, fields={"t": t})
    r = run("map", tmp_path / "a", tmp_path / "b", "--out", tmp_path / "out", "--no-progress")
    assert r.exit_code == 0, r.output
    assert "session 1: " in r.stdout and "aligned" in r.stdout
    for s in (0, 1):
        assert f"session {s} deskew: 11 scans deskewed with their per-point times" in r.stdout
        assert f"session {s} odometry: " in r.stdout and "repaired by the turn search" in r.stdout
    first = inverse(drive.poses[0])
    truth = np.concatenate([transform_points(first @ T, scan) for T, scan in zip(drive.poses, drive.scans)])

    def off(points: np.ndarray) -> float:  # share of points more than 0.15 m from the true surfaces
        return float(np.mean(nearest_neighbours(truth, points, 1)[1][:, 0] > 0.15))

    raw = np.concatenate([transform_points(first @ T, pts) for T, (pts, _) in zip(drive.poses, bent)])
    assert off(raw) > 0.06
    assert off(np.asarray(read_point_cloud(tmp_path / "out" / "map.ply"))) < 0.03


def test_slam_deskews_a_folder_of_pcd_scans_by_their_point_times_where_their_names_give_the_period(tmp_path) -> None:
    """Ouster-like PCD scans with a per-point ``t`` field (a 0.1 s sweep, scans 0.5 s apart): with file names that
    are times the summary reports each sweep spanning 0.2 of the time between scans; with counters for names
    (``full0.pcd`` ...) the time between scans is unknown: the scans are not deskewed, which it says, until the
    turning steps have told the share (``odometry.estimate_sweep_share``) or ``--scan-period`` or the config's
    ``odometry.scan_period`` gives it."""
    from bufferx_o3d.io import write_point_cloud
    from bufferx_o3d.pipelines.simulation import simulate_handheld, sweep_skewed

    drive = simulate_handheld("vlp16", frames=12, seed=0)
    for name, pattern in (("stamped", "{stamp:.6f}.pcd"), ("counted", "full{k}.pcd")):
        folder = tmp_path / name
        folder.mkdir()
        for k, (pts, t) in enumerate(sweep_skewed(drive, 0.2)):
            write_point_cloud(folder / pattern.format(stamp=1.7e9 + 0.5 * k, k=k), pts, fields={"t": t})
        r = run("slam", folder, "--out", tmp_path / f"out-{name}", "--no-progress", "--query-every", "100")
        assert r.exit_code == 0, r.output
        if name == "stamped":
            assert "deskew: 11 scans deskewed with their per-point times" in r.stdout
            assert "spanning a median 0.20 of the time since the scan before" in r.stdout
        else:
            assert "with per-point times not deskewed: the time between scans is unknown" in r.stdout
            assert "--scan-period" in r.stdout
            # the first turning steps tell the share; the scans after the estimate are deskewed with it
            assert "estimated from the scans' turning steps: 0.20" in r.stdout
            r = run("slam", folder, "--out", tmp_path / "out-flag", "--no-progress", "--query-every", "100",
                    "--scan-period", "0.5")  # fmt: skip
            assert r.exit_code == 0, r.output
            assert "spanning a median 0.20 of the time since the scan before" in r.stdout
            config = tmp_path / "period.json"
            config.write_text(json.dumps({"odometry": {"scan_period": 0.5}}))
            r = run("slam", folder, "--out", tmp_path / "out-period", "--no-progress", "--query-every", "100",
                    "--config", config)  # fmt: skip
            assert r.exit_code == 0, r.output
            assert "spanning a median 0.20 of the time since the scan before" in r.stdout
