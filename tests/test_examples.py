"""Every example script runs end to end in its --quick mode on simulated data.

With the bundled BUFFER-X weights the examples use BUFFER-X (their default); without them, Open3D's
FPFH + RANSAC (``--method fpfh``), since an untrained network cannot register.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import open3d as o3d

from bufferx_o3d.weights import bundled_weights_available

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
METHOD = "bufferx" if bundled_weights_available() else "fpfh"


def _run(name: str, *args: str) -> None:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--quick", *args])


def _numbers(pattern: str, text: str) -> list[float]:
    match = re.search(pattern, text)
    assert match, f"{pattern!r} not in output:\n{text}"
    return [float(g) for g in match.groups()]


def test_replace_fpfh_ransac(capsys) -> None:
    _run("replace_fpfh_ransac", "--compare" if METHOD == "bufferx" else "--method=fpfh")
    out = capsys.readouterr().out
    rte, rre = _numbers(rf"{METHOD}\s.*after ICP ([\d.]+) m / ([\d.]+) deg", out)
    assert rte < 0.05 and rre < 1.0


def test_multiway_registration(tmp_path, capsys) -> None:
    _run("multiway_registration", f"--method={METHOD}", f"--out={tmp_path}")
    out = capsys.readouterr().out
    odometry, graph = _numbers(r"ATE: chained odometry ([\d.]+) m, pose graph ([\d.]+) m", out)
    assert graph < 0.1
    assert len(o3d.io.read_point_cloud(str(tmp_path / "map.ply")).points) > 1000
    assert len(o3d.io.read_pose_graph(str(tmp_path / "pose_graph.json")).nodes) == 6


def test_slam_loop_closure(tmp_path, capsys) -> None:
    # plain KISS-ICP odometry, which drifts on this drive (0.87 m; with the odometry's safety net 0.11 m, and little
    # is left for the closures to repair)
    _run("slam_loop_closure", f"--method={METHOD}", "--inject-wrong-closure", "--no-safety-net", f"--out={tmp_path}")
    out = capsys.readouterr().out
    accepted, verified = _numbers(r"(\d+) of (\d+) closures accepted", out)
    assert accepted >= 1, out  # the revisit closes the loop, however far the odometry drifted (seed 0: 2.3 %)
    kept, right, wrong = _numbers(r"in the graph at the end: (\d+), (\d+) right and (\d+) wrong", out)
    assert kept == right >= 1 and wrong == 0
    odometry, closed = _numbers(r"ATE: odometry only ([\d.]+) m, with loop closures ([\d.]+) m", out)
    # measured (AMD EPYC, one thread): 0.873 -> 0.266 m, a 70 % fall; asked: at least 35 %, half of it
    assert closed < 0.65 * odometry
    weight, injected = _numbers(r"wrong closure \d+ <- \d+ injected: graph weight ([\d.]+), ATE ([\d.]+) m", out)
    assert weight < 0.01 and injected < closed + 0.05


def test_multi_session_mapping(tmp_path, capsys) -> None:
    _run("multi_session_mapping", f"--method={METHOD}", f"--out={tmp_path}")
    out = capsys.readouterr().out
    for s in (1, 2):  # three sessions, three LiDARs, each a third of a session further on
        # Against ground truth in the first session's frame, so the first session's own odometry drift counts too.
        rte, rre = _numbers(rf"session {s}: alignment error ([\d.]+) m / ([\d.]+) deg", out)
        assert rte < 1.0 and rre < 2.0
    aligned, total, ate = _numbers(r"(\d+) of (\d+) sessions in the map; merged-map ATE [^)]*\) ([\d.]+) m", out)
    assert aligned == total == 3 and ate < 0.5
    assert (tmp_path / "map.ply").is_file() and len(list((tmp_path / "descriptors").glob("*.npy"))) == 36
