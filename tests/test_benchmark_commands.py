"""The ``bufferx benchmark`` command end to end on a real pair laid out as 3DMatch (skipped without the data)."""

from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from bufferx_o3d.benchmark.commands import benchmark, parse_datasets
from bufferx_o3d.io import read_point_cloud, write_log, write_point_cloud

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "3dmatch_pair"

app = typer.Typer()
app.command()(benchmark)


def test_benchmark_command_writes_the_report(tmp_path):
    if not DATA.is_dir():
        pytest.skip(f"no real data at {DATA}")
    scene = tmp_path / "data" / "3dmatch" / "scene"
    write_point_cloud(scene / "cloud_bin_0.ply", read_point_cloud(DATA / "source.ply"))
    write_point_cloud(scene / "cloud_bin_1.ply", read_point_cloud(DATA / "target.ply"))
    write_log(scene / "gt.log", {(0, 1): np.linalg.inv(np.loadtxt(DATA / "gt.txt"))}, 2)
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app,
        [
            "--suite",
            "real",
            "--root",
            str(tmp_path / "data"),
            "--datasets",
            "3dmatch",
            "--methods",
            "fpfh-ransac",
            "--ransac-iterations",
            "5000",
            "--workers",
            "1",
            "--calibration-pairs",
            "0",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "FPFH + RANSAC" in result.output and "100.00" in result.output
    assert {"report.md", "pairs.csv", "pairs.json", "summary.json", "success_rates.png"} <= {
        p.name for p in out.iterdir()
    }


def test_bad_arguments_exit_with_a_message(tmp_path):
    result = CliRunner().invoke(app, ["--methods", "ransac", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "unknown method 'ransac'" in result.output
    result = CliRunner().invoke(app, ["--suite", "real", "--out", str(tmp_path)])
    assert result.exit_code == 2 and "give the root" in result.output


def test_dataset_lists():
    assert len(parse_datasets("all")) == 11 and parse_datasets("all+hetero")[-1] == "kaist-hetero"
    assert parse_datasets("kitti, eth") == ["kitti", "eth"]
