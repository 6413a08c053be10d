"""``bufferx validate --real-data``: the real samples of ../shared/data, matching figures and registration."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from bufferx_o3d.cli import app
from bufferx_o3d.datasets.samples import load_shared_samples

from conftest import shared_data


def test_the_shared_samples_load_as_pairs_with_the_paper_criteria():
    pairs = {p.dataset: p for p in load_shared_samples(shared_data())}
    assert set(pairs) == {"3dmatch-sample", "kitti-sample"}
    assert pairs["3dmatch-sample"].criteria.rte == 0.3 and pairs["3dmatch-sample"].criteria.rre == 15.0
    assert pairs["kitti-sample"].criteria.rte == 2.0 and pairs["kitti-sample"].criteria.rre == 5.0
    # KITTI scan 5 lies about 4 m ahead of scan 0 (0.7-0.9 m per frame)
    assert 3.0 < float((pairs["kitti-sample"].T_gt[:3, 3] ** 2).sum() ** 0.5) < 5.0


def test_validate_real_data_reports_matching_and_registration_of_both_samples(tmp_path):
    root = shared_data()
    out = tmp_path / "report.json"
    r = CliRunner().invoke(app, ["validate", "--pairs-per-seed", "0", "--real-data", str(root), "--out", str(out)])
    assert r.exit_code == 0, r.output
    report = json.loads(out.read_text())
    assert report["pairs"] == 0 and "matching" not in report
    for name in ("3dmatch-sample", "kitti-sample"):
        m, reg = report["real_data"][name]["matching"], report["real_data"][name]["registration"]
        assert reg["success"], (name, reg)
        # learned descriptors find far more true matches than FPFH on the same keypoints (see the model card)
        assert m["inlier_ratio"] > 2 * m["fpfh_inlier_ratio"], (name, m)
        assert m["tolerance"] >= 2 * m["voxel_size"]


@pytest.mark.parametrize("make", ["missing", "empty"])
def test_validate_real_data_names_a_folder_without_samples(tmp_path, make):
    folder = tmp_path / "data"
    if make == "empty":
        folder.mkdir()
    r = CliRunner().invoke(app, ["validate", "--pairs-per-seed", "0", "--real-data", str(folder)])
    assert r.exit_code == 2
    expected = {"missing": "no folder of real samples", "empty": "holds neither 3dmatch_pair/ nor kitti00_seq/"}[make]
    assert expected in " ".join(r.output.replace("│", " ").split()), r.output
