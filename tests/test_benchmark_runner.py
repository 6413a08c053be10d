"""The runner on a real 3DMatch pair laid out on disk: oracle sweep, resume, and identical results from the
inline, process-pool and Ray engines."""

import json
from pathlib import Path

import numpy as np
import pytest

from bufferx_o3d.benchmark.methods import MethodOptions, parse_methods
from bufferx_o3d.benchmark.runner import BenchmarkSettings, run_benchmark
from bufferx_o3d.datasets import get_dataset
from bufferx_o3d.datasets.sim import overlap_information_matrix
from bufferx_o3d.io import read_point_cloud, write_info, write_log, write_point_cloud

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "3dmatch_pair"


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """A 3DMatch-layout scene: fragments 0, 2 are the source, 1, 3 the target -> pairs 0-1, 2-3, 0-3."""
    if not DATA.is_dir():
        pytest.skip(f"no real data at {DATA}")
    src, tgt = read_point_cloud(DATA / "source.ply"), read_point_cloud(DATA / "target.ply")
    T = np.loadtxt(DATA / "gt.txt")
    root = tmp_path_factory.mktemp("3dmatch")
    scene = root / "scene"
    for i, pts in enumerate([src, tgt, src, tgt]):
        write_point_cloud(scene / f"cloud_bin_{i}.ply", pts[::2])
    pairs = [(0, 1), (2, 3), (0, 3)]
    write_log(scene / "gt.log", {p: np.linalg.inv(T) for p in pairs}, 4)
    info = overlap_information_matrix(src[::2], tgt[::2], T)
    write_info(scene / "gt.info", {p: info for p in pairs}, 4)
    return root


def settings(**kw) -> BenchmarkSettings:
    base = dict(
        methods=tuple(parse_methods("fpfh-ransac,fpfh-ransac+oracle")),
        options=MethodOptions(ransac_iterations=10000),
        pairs_per_dataset=2,
        calibration_pairs=1,
        voxel_grid=(0.06, 0.1),
        progress=False,
    )
    base.update(kw)
    return BenchmarkSettings(**base)


def poses(run) -> dict:
    return {(r["dataset"], r["pair_id"], r["method"]): r["T_est"] for r in run.records}


def test_oracle_sweep_scores_and_resume(root, tmp_path):
    ds = get_dataset("3dmatch", root)
    run = run_benchmark([ds], settings(), tmp_path)
    assert len(run.records) == 4 and {r["pair_id"] for r in run.records} == {"scene/0_1", "scene/2_3"}
    # The sweep ran on the held-out pair only, once per grid voxel.
    sweep = [json.loads(line) for line in (tmp_path / "calibration.jsonl").read_text().splitlines()]
    assert sorted((r["pair_id"], r["voxel_size"]) for r in sweep) == [("scene/0_3", 0.06), ("scene/0_3", 0.1)]
    chosen = run.oracle["3dmatch"]["fpfh-ransac"]["voxel_size"]
    assert chosen in (0.06, 0.1)
    oracle_records = [r for r in run.records if r["method"] == "fpfh-ransac+oracle"]
    assert all(r["voxel_size"] == chosen for r in oracle_records)
    for r in run.records:
        assert r["success"] and r["rmse"] < 0.2 and r["peak_rss_mb"] > 0 and r["timings"]["features"] > 0
    lines = (tmp_path / "results.jsonl").read_text()
    again = run_benchmark([ds], settings(), tmp_path)
    assert (tmp_path / "results.jsonl").read_text() == lines and poses(again) == poses(run)
    assert len(again.meta["sessions"]) == 2 and again.meta["wall_time_s"] >= run.meta["wall_time_s"]
    with pytest.raises(ValueError, match="other settings"):
        run_benchmark([ds], settings(options=MethodOptions(ransac_iterations=10)), tmp_path)


@pytest.mark.parametrize("engine, workers", [("process", 2), ("ray", 1)])
def test_engines_give_identical_results(root, tmp_path, engine, workers):
    if engine == "ray":
        pytest.importorskip("ray")
    ds = get_dataset("3dmatch", root)
    methods = tuple(parse_methods("fpfh-ransac"))
    inline = run_benchmark([ds], settings(methods=methods), tmp_path / "inline")
    other = run_benchmark([ds], settings(methods=methods, engine=engine, workers=workers), tmp_path / engine)
    assert len(other.records) == 2 and poses(other) == poses(inline)


def test_an_unreadable_pair_is_a_recorded_failure(root, tmp_path):
    broken = tmp_path / "broken"
    (broken / "scene").mkdir(parents=True)
    for name in ("gt.log", "gt.info", "cloud_bin_0.ply", "cloud_bin_1.ply"):
        (broken / "scene" / name).write_bytes((root / "scene" / name).read_bytes())
    ds = get_dataset("3dmatch", broken)  # fragments 2 and 3 are missing
    run = run_benchmark(
        [ds], settings(methods=tuple(parse_methods("fpfh-ransac")), pairs_per_dataset=None), tmp_path / "out"
    )
    by_pair = {r["pair_id"]: r for r in run.records}
    assert by_pair["scene/0_1"]["success"]
    assert not by_pair["scene/2_3"]["success"] and "cloud_bin_2.ply" in by_pair["scene/2_3"]["error"]


def test_unavailable_methods_are_listed_not_run(root, tmp_path):
    from bufferx_o3d.weights import bundled_weights_available

    if bundled_weights_available():
        pytest.skip("bundled weights exist")
    ds = get_dataset("3dmatch", root)
    run = run_benchmark([ds], settings(methods=tuple(parse_methods("bufferx,fpfh-ransac"))), tmp_path)
    assert "weights" in run.unavailable["bufferx"] and {r["method"] for r in run.records} == {"fpfh-ransac"}


def test_speed_mode_warm_up_leaves_the_results_unchanged(root, tmp_path):
    ds = get_dataset("3dmatch", root)
    methods = tuple(parse_methods("fpfh-ransac"))
    plain = run_benchmark([ds], settings(methods=methods), tmp_path / "plain")
    warm = run_benchmark([ds], settings(methods=methods, warmup=True), tmp_path / "warm")
    assert poses(warm) == poses(plain)


def test_settings_are_checked_up_front():
    for kw, message in (
        (dict(engine="dask"), "unknown engine"),
        (dict(workers=0), "workers"),
        (dict(calibration_pairs=0), "calibration pair"),
        (dict(methods=()), "no methods"),
        (dict(pairs_per_dataset=0), "pairs_per_dataset"),
    ):
        with pytest.raises(ValueError, match=message):
            settings(**kw)


class _SlowSet:
    """A dataset that needs a slow one-off preparation (like a simulated set) before its pairs exist."""

    def __init__(self, name, n, delay, fail=False):
        import threading

        self.name, self.n, self.delay, self.fail = name, n, delay, fail
        self._ready = threading.Event()

    @property
    def ready(self):
        return self._ready.is_set()

    def prepare(self):
        import time

        time.sleep(self.delay)
        if self.fail:
            raise ValueError(f"{self.name}: the simulator failed")
        self._ready.set()


def test_ready_datasets_are_served_while_others_are_being_made():
    from bufferx_o3d.benchmark.runner import Preparer, _interleave

    fast, slow = _SlowSet("fast", 3, 0.0), _SlowSet("slow", 2, 0.5)
    made = []

    def jobs_of(d):
        for i in range(d.n):
            assert d.ready, "a job was asked of a set still being made"
            made.append((d.name, i))
            yield (d.name, i)

    preparer = Preparer([fast, slow])
    out = list(_interleave([slow, fast], jobs_of, preparer))
    assert sorted(out) == [("fast", 0), ("fast", 1), ("fast", 2), ("slow", 0), ("slow", 1)]
    assert out[0][0] == "fast"  # the slow set did not hold up the ready one


def test_finish_waits_for_every_set_and_reraises_a_failure():
    """What speed mode calls before timing anything: no set may still be in the making."""
    from bufferx_o3d.benchmark.runner import Preparer

    sets = [_SlowSet("a", 1, 0.2), _SlowSet("b", 1, 0.3)]
    Preparer(sets).finish()
    assert all(d.ready for d in sets)
    Preparer(sets).finish()  # nothing pending: returns at once
    with pytest.raises(ValueError, match="the simulator failed"):
        Preparer([_SlowSet("bad", 1, 0.1, fail=True)]).finish()


def test_speed_mode_makes_every_simulated_set_before_the_first_registration(tmp_path, monkeypatch):
    from bufferx_o3d.benchmark import runner
    from bufferx_o3d.datasets.registry import get_suite

    sets = get_suite("sim", ["3dmatch-like", "kitti-like"], None, 1, 7)
    assert not any(d.ready for d in sets)
    seen = []
    real = runner.run_method

    def spy(pair, run, *args, **kw):
        seen.append(all(d.ready for d in sets))
        return real(pair, run, *args, **kw)

    monkeypatch.setattr(runner, "run_method", spy)
    runner.run_benchmark(
        sets,
        settings(methods=tuple(parse_methods("fpfh-ransac")), pairs_per_dataset=1, calibration_pairs=1, warmup=True),
        tmp_path / "out",
    )
    assert seen and all(seen)


def test_a_failed_preparation_stops_the_run_with_its_reason():
    from bufferx_o3d.benchmark.runner import Preparer, _interleave

    bad = _SlowSet("bad", 2, 0.0, fail=True)
    with pytest.raises(ValueError, match="the simulator failed"):
        list(_interleave([bad], lambda d: iter([(d.name, 0)]), Preparer([bad])))
