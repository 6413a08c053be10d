"""Scored records on disk: an interrupted line is skipped and the next append starts on a fresh line; peak
memory of a block."""

import json
import math

import numpy as np

from bufferx_o3d.benchmark.memory import PeakMemory
from bufferx_o3d.benchmark.store import RecordStore, result_key


def test_store_survives_a_cut_line(tmp_path):
    store = RecordStore(tmp_path / "results.jsonl", result_key)
    store.append([{"dataset": "d", "pair_id": "p0", "method": "m", "rte": np.float32(0.5), "T": np.eye(2)}])
    with open(store.path, "a") as fh:
        fh.write('{"dataset": "d", "pair_id": "p1", "me')  # killed mid-write
    assert store.done() == {("d", "p0", "m")}
    store.append([{"dataset": "d", "pair_id": "p2", "method": "m", "rmse": math.nan}])
    records = store.load()
    assert [r["pair_id"] for r in records] == ["p0", "p2"]
    assert records[0]["T"] == [[1.0, 0.0], [0.0, 1.0]] and records[1]["rmse"] is None
    json.loads(store.path.read_text().splitlines()[-1])


def test_peak_memory_of_a_block():
    with PeakMemory() as mem:
        block = np.ones(20_000_000)  # 160 MB
        block[::4096] = 2.0
    del block
    assert mem.peak_mb >= mem.start_mb and mem.peak_mb > 100
    if mem.exact:
        assert mem.delta_mb > 120
