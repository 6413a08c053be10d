"""Tables, ranks, CSV/JSON and figures from hand-made records with known answers."""

import csv
import json

import pytest

from bufferx_o3d.benchmark.methods import ALL_METHODS, KNOWN_METHODS
from bufferx_o3d.benchmark.report import (
    METHOD_ORDER,
    average_ranks,
    speed_table,
    success_table,
    summarize,
    write_report,
)


def record(dataset, pair, method, success, rte=0.1, rre=1.0, time=1.0, **kw):
    r = {
        "dataset": dataset,
        "pair_id": pair,
        "method": method,
        "label": method,
        "success": success,
        "found": True,
        "rte": rte,
        "rre": rre,
        "rmse": None,
        "voxel_size": 0.05,
        "total_time": time,
        "timings": {"features": time / 2, "solver": time / 2},
        "peak_rss_mb": 500.0,
        "peak_delta_mb": 50.0,
        "criteria": {"rte": 2.0, "rre": 5.0},
        "error": None,
        "overlap": None,
    }
    r.update(kw)
    return r


RECORDS = [
    # kitti-like: bufferx 2/2, fpfh-ransac 1/2 (rte 0.2 on its success), kiss-matcher 1/2 -> tie for second.
    record("kitti-like", "a", "bufferx", True, rte=0.1, rre=1.0),
    record("kitti-like", "b", "bufferx", True, rte=0.3, rre=3.0),
    record("kitti-like", "a", "fpfh-ransac", True, rte=0.2),
    record("kitti-like", "b", "fpfh-ransac", False, rte=5.0, rre=40.0),
    record("kitti-like", "a", "kiss-matcher", False, error="RuntimeError: boom"),
    record("kitti-like", "b", "kiss-matcher", True),
    # eth-like: everyone 1/1 -> all tie at rank 2.
    record("eth-like", "a", "bufferx", True),
    record("eth-like", "a", "fpfh-ransac", True),
    record("eth-like", "a", "kiss-matcher", True),
]


def test_method_order_covers_every_method():
    assert set(METHOD_ORDER) == set(KNOWN_METHODS) >= set(ALL_METHODS)


def test_speed_table_compares_medians_on_common_pairs():
    recs = [
        record("kitti-like", p, "fpfh-ransac+oracle", True, time=t) for p, t in (("a", 1.0), ("b", 3.0), ("c", 9.0))
    ]
    # bufferx-fast ran on a and b only, so pair c is left out of both medians
    recs += [
        record("kitti-like", p, "bufferx-fast", ok, time=t, rte=e)
        for p, t, ok, e in (("a", 1.0, True, 0.02), ("b", 1.5, False, 3.0))
    ]
    table = speed_table(recs, ["bufferx-fast", "fpfh-ransac+oracle"])
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in table.splitlines()[2:]}
    # common pairs a, b: fpfh median 2.0, fast median 1.25 -> ratio 0.62
    # median errors over the successes only: fast's failed pair b (RTE 3 m) is left out
    assert rows["FPFH + RANSAC + oracle"][:5] == ["2", "100", "10.0 / 1.00", "2.00", "1.00"]
    assert rows["BUFFER-X fast"][:5] == ["2", "50", "2.0 / 1.00", "1.25", "0.62"]
    assert "features 0.62" in rows["BUFFER-X fast"][5]


def test_summary_uses_successes_only_for_errors():
    s = summarize(RECORDS)
    b = s[("kitti-like", "bufferx")]
    assert b["success_rate"] == 100.0 and b["rte_cm"] == pytest.approx(20.0) and b["rre_deg"] == pytest.approx(2.0)
    assert b["rte_median_cm"] == pytest.approx(20.0) and b["rre_median_deg"] == pytest.approx(2.0)
    f = s[("kitti-like", "fpfh-ransac")]
    assert f["success_rate"] == 50.0 and f["rte_cm"] == pytest.approx(20.0) and f["stage_time_s"]["solver"] == 0.5
    assert s[("kitti-like", "kiss-matcher")]["errors"] == 1


def test_average_rank_shares_ties():
    s = summarize(RECORDS)
    ranks = average_ranks(s, ["kitti-like", "eth-like"], ["fpfh-ransac", "kiss-matcher", "bufferx"])
    # kitti: bufferx 1, the two 50 % methods share (2 + 3) / 2 = 2.5; eth: all share 2.
    assert ranks == {"bufferx": 1.5, "fpfh-ransac": 2.25, "kiss-matcher": 2.25}


def test_success_table_layout():
    s = summarize(RECORDS)
    table = success_table(s, ["kitti-like", "eth-like"], ["fpfh-ransac", "bufferx"]).splitlines()
    assert table[0] == "| Method | KITTI-like | ETH-like | Avg. rank |"
    assert table[2] == "| FPFH + RANSAC | 50.00 | **100.00** | 1.75 |"
    assert table[3] == "| BUFFER-X (ours) | **100.00** | **100.00** | **1.25** |"


def test_write_report_files(tmp_path):
    oracle = {"kitti-like": {"fpfh-ransac": {"voxel_size": 0.4, "successes": 2, "pairs": 2, "sweep": {}}}}
    meta = {
        "started": "2026-12-13T00:00:00+00:00",
        "wall_time_s": 90.0,
        "engine": "process",
        "workers": 2,
        "cpu_count": 2,
        "unavailable": {"bufferx-km": "no kiss"},
    }
    files = write_report(tmp_path, RECORDS, oracle, meta, command="bufferx benchmark --suite sim")
    text = files["markdown"].read_text()
    assert "`bufferx benchmark --suite sim`" in text and "wall time 1.5 min" in text
    assert "| KITTI-like | 0.4 m (2/2) |" in text and "no kiss" in text and "1 registrations raised" in text
    assert "KITTI-like: RTE < 2 m, RRE < 5 deg" in text
    with open(files["csv"]) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(RECORDS) and rows[0]["t_features"] == "0.5"
    assert len(json.loads(files["json"].read_text())) == len(RECORDS)
    for key in ("success_plot", "error_plot", "timing_plot"):
        assert files[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and files[key].stat().st_size > 10_000
    with pytest.raises(ValueError, match="no scored pairs"):
        write_report(tmp_path, [], {}, meta)


def test_datasets_follow_table_1_order_whatever_finished_first():
    from bufferx_o3d.benchmark.report import ordered_datasets

    recs = [record(d, "a", "bufferx", True) for d in ("oxford-like", "my-scans", "3dmatch-like", "kitti")]
    assert ordered_datasets(recs) == ["3dmatch-like", "kitti", "oxford-like", "my-scans"]
