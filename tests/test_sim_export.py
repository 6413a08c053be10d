"""Export layouts round-trip through Open3D's readers and a KITTI .bin reader; same seed, same bytes."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import typer
from typer.testing import CliRunner

from bufferx_o3d.io import read_log, read_point_cloud, read_poses
from bufferx_o3d.sim import generate_pairs, generate_sequence
from bufferx_o3d.sim.commands import render, simulate
from bufferx_o3d.sim.export import export_3dmatch, export_kitti
from bufferx_o3d.sim.render import render_clouds


@pytest.fixture(scope="module")
def mit_pairs():
    return generate_pairs("mit-like", 3, seed=4)


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_3dmatch_layout_round_trip(mit_pairs, tmp_path):
    export_3dmatch(mit_pairs, tmp_path)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["preset"] == "mit-like" and manifest["seed"] == 4 and manifest["layout"] == "3dmatch"
    assert manifest["sensors"][0]["name"] == "vlp16" and manifest["criteria"] == {"rte": 2.0, "rre": 5.0}
    assert len(manifest["pairs"]) == 3
    for rec, pair in zip(manifest["pairs"], mit_pairs):
        src = np.asarray(o3d.io.read_point_cloud(str(tmp_path / rec["source"])).points)
        tgt = np.asarray(o3d.io.read_point_cloud(str(tmp_path / rec["target"])).points)
        np.testing.assert_allclose(src, pair.source, atol=1e-4)  # float32 on disk
        np.testing.assert_allclose(tgt, pair.target, atol=1e-4)
    log = tmp_path / "scene_000" / "gt.log"
    (i, j), T = next(iter(read_log(log).items()))
    n = int(log.read_text().split()[2])
    assert n == len(list((tmp_path / "scene_000").glob("cloud_bin_*.ply")))
    np.testing.assert_allclose(T, mit_pairs[0].T_gt, atol=1e-9)
    src = read_point_cloud(tmp_path / "scene_000" / f"cloud_bin_{j}.ply")
    np.testing.assert_allclose(src, mit_pairs[0].source, atol=1e-4)


def test_kitti_layout_round_trip_and_same_bytes(tmp_path):
    seq = generate_sequence("mit-like", 3, seed=5)
    export_kitti(seq, tmp_path / "a")
    export_kitti(generate_sequence("mit-like", 3, seed=5), tmp_path / "b")
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    for k, scan in enumerate(seq.scans):
        raw = np.fromfile(tmp_path / "a" / "velodyne" / f"{k:06d}.bin", dtype="<f4").reshape(-1, 4)
        np.testing.assert_allclose(raw[:, :3], scan, atol=1e-4)
        np.testing.assert_allclose(read_point_cloud(tmp_path / "a" / "velodyne" / f"{k:06d}.bin"), raw[:, :3])
    poses = read_poses(tmp_path / "a" / "poses.txt")
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(poses[2], np.linalg.inv(seq.poses[0]) @ seq.poses[2], atol=1e-6)
    assert len((tmp_path / "a" / "times.txt").read_text().split()) == 3


def test_cli_simulate_list_render_and_errors(tmp_path):
    app = typer.Typer()
    app.command("simulate")(simulate)
    app.command("render")(render)
    runner = CliRunner()
    assert runner.invoke(app, ["simulate", "--list"]).exit_code == 0
    res = runner.invoke(
        app,
        [
            "simulate",
            "--preset",
            "objects-like",
            "--pairs",
            "1",
            "--out",
            str(tmp_path),
            "--seed",
            "3",
            "--renders",
            "1",
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "pairs" / "scene_000" / "gt.log").exists()
    assert (tmp_path / "renders" / "pair_000.png").stat().st_size > 5000
    png = tmp_path / "pair.png"
    res = runner.invoke(app, ["render", str(tmp_path / "pairs" / "scene_000"), "--out", str(png)])
    assert res.exit_code == 0 and png.read_bytes()[:4] == b"\x89PNG"
    assert runner.invoke(app, ["simulate", "--preset", "nope", "--out", str(tmp_path)]).exit_code != 0
    assert runner.invoke(app, ["simulate", "--preset", "kitti-like"]).exit_code != 0  # no --out
    with pytest.raises(ValueError, match="empty"):
        render_clouds(tmp_path / "x.png", [np.zeros((0, 3))])
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "missing" / "gt.log")
