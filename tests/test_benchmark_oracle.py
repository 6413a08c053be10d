"""The oracle voxel choice on hand-made sweep records."""

import pytest

from bufferx_o3d.benchmark.oracle import choose_voxel, parse_voxel_grid


def rec(v, success, rte=0.1, t=1.0):
    return {"voxel_size": v, "success": success, "rte": rte, "total_time": t}


def test_most_successes_then_lower_median_rte_then_faster():
    records = [
        rec(0.1, True, 0.3),
        rec(0.1, True, 0.5),
        rec(0.2, True, 0.2),
        rec(0.2, False, 9.0),
        rec(0.4, True, 0.2, t=5.0),
        rec(0.4, True, 0.2, t=5.0),
        rec(0.05, True, 0.2),
        rec(0.05, True, 0.2),
    ]
    choice = choose_voxel(records)
    # 0.4 and 0.05 both 2/2 with median RTE 0.2 (better than 0.1's 0.4); 0.05 is faster.
    assert choice["voxel_size"] == 0.05 and (choice["successes"], choice["pairs"]) == (2, 2)
    assert choice["sweep"] == {"0.05": 2, "0.1": 2, "0.2": 1, "0.4": 2}


def test_no_success_keeps_the_fastest():
    assert choose_voxel([rec(0.1, False, t=3.0), rec(0.4, False, t=1.0)])["voxel_size"] == 0.4
    with pytest.raises(ValueError, match="no calibration records"):
        choose_voxel([])


def test_parse_voxel_grid():
    assert parse_voxel_grid("0.025, 0.1,0.4") == (0.025, 0.1, 0.4)
    for bad in ("", "0.1,abc", "0.1,-0.2", "0.1,0.1"):
        with pytest.raises(ValueError, match="voxel grid"):
            parse_voxel_grid(bad)
