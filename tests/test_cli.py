"""The `bufferx` command line, run as a real subprocess on real files."""

import json
import subprocess
import sys

import numpy as np
import pytest

from bufferx_o3d.io import write_point_cloud

from conftest import apply, rigid

BUFFERX = [sys.executable, "-m", "bufferx_o3d.cli"]


def run(*args, timeout=600):
    return subprocess.run([*BUFFERX, *map(str, args)], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def files(room_pair, tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    src = room_pair[0]
    T = rigid(np.random.default_rng(11), 0.5)
    write_point_cloud(d / "src.ply", src)
    write_point_cloud(d / "tgt.pcd", apply(T, src))
    return d, T


def test_version_and_help():
    out = run("--version")
    assert out.returncode == 0 and out.stdout.startswith("bufferx-o3d ")
    out = run("--help")
    assert out.returncode == 0 and "register" in out.stdout


def test_register_two_files_prints_pose_writes_it_and_a_picture(files, untrained_weights):
    d, T = files
    out = run(
        "register",
        d / "src.ply",
        d / "tgt.pcd",
        "--weights",
        untrained_weights,
        "--output",
        d / "pose.txt",
        "--visualize",
        d / "ba.png",
        "--json",
    )
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    pose = np.loadtxt(d / "pose.txt")
    assert info["success"] and np.allclose(np.array(info["transformation"]), pose, atol=1e-6)
    assert np.linalg.norm(pose[:3, 3] - T[:3, 3]) < 0.1  # a few voxels: keypoints of the two files differ
    assert (d / "ba.png").stat().st_size > 10_000


def test_bad_input_exits_2_with_one_line_on_stderr(tmp_path, untrained_weights):
    out = run("register", tmp_path / "nope.ply", tmp_path / "nope2.ply", "--weights", untrained_weights)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "not found" in lines[0]
    write_point_cloud(tmp_path / "few.xyz", np.random.default_rng(0).random((5, 3)))
    out = run("register", tmp_path / "few.xyz", tmp_path / "few.xyz", "--weights", untrained_weights)
    assert out.returncode == 2 and "at least" in out.stderr


def test_unrelated_clouds_exit_1_no_pose(tmp_path, untrained_weights):
    rng = np.random.default_rng(0)
    write_point_cloud(tmp_path / "a.npy", rng.random((800, 3)))
    write_point_cloud(tmp_path / "b.npy", rng.random((800, 3)) * [5, 1, 0.2])
    out = run("register", tmp_path / "a.npy", tmp_path / "b.npy", "--weights", untrained_weights, "--json")
    info = json.loads(out.stdout)
    assert out.returncode == 1 and not info["success"]
    assert np.array_equal(info["transformation"], np.eye(4)) and "consensus inliers" in info["message"]


def test_simulate_list_through_a_pipe_is_untruncated_and_parseable():
    from bufferx_o3d.sim.presets import list_presets

    # stdout is a pipe here, as in `bufferx simulate --list | cut -f1`
    out = run("simulate", "--list")
    assert out.returncode == 0, out.stderr
    header, *rows = out.stdout.splitlines()
    assert header.split("\t")[0] == "preset" and "\u2026" not in out.stdout
    assert [r.split("\t")[0] for r in rows] == list(list_presets())
    assert all(len(r.split("\t")) == len(header.split("\t")) for r in rows)
    out = run("simulate", "--list", "--json")
    assert [p["preset"] for p in json.loads(out.stdout)] == list(list_presets())
