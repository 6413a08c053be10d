"""Simulated mirrors as benchmark datasets: pairs from the project's simulator, calibration pairs kept apart."""

import numpy as np
import pytest

from bufferx_o3d.datasets import get_dataset
from bufferx_o3d.metrics import compute_rmse_3dmatch, score_registration

pytest.importorskip("bufferx_o3d.sim")


def test_kitti_like_pairs_and_calibration_pairs():
    ds = get_dataset("kitti-like", n_pairs=1, seed=3)
    pair = ds[0]
    assert pair.dataset == "kitti-like" and pair.pair_id == "kitti-like/seed3/0"
    assert (pair.criteria.rte, pair.criteria.rre) == (2.0, 5.0) and pair.info is None
    assert 0.0 < pair.meta["overlap"] <= 1.0
    assert score_registration(pair.T_gt, pair.T_gt, pair.criteria).success
    calib = ds.calibration_pairs(1)
    assert calib.pair_id(0) != ds.pair_id(0) and calib.name == ds.name
    assert calib[0].source.shape != pair.source.shape or not np.allclose(calib[0].source, pair.source)
    assert ds.test_indices(5, calibration=1) == [0]


def test_rmse_presets_get_an_information_matrix_from_the_overlap():
    pair = get_dataset("3dmatch-like", n_pairs=1)[0]
    assert pair.criteria.rmse == 0.2 and pair.info is not None and pair.info[0, 0] >= 100
    assert compute_rmse_3dmatch(pair.T_gt, pair.T_gt, pair.info) == pytest.approx(0.0, abs=1e-9)
    shifted = pair.T_gt.copy()
    shifted[:3, 3] += [0.1, 0.0, 0.0]
    assert compute_rmse_3dmatch(shifted, pair.T_gt, pair.info) == pytest.approx(0.1, rel=1e-6)
