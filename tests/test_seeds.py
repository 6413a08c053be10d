"""The seed plan: disjoint splits, and every entry point refuses seeds of another split."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bufferx_o3d.cli import app
from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.seeds import (
    SPLITS,
    TEST,
    TRAIN,
    TUNING,
    VALIDATION_SEEDS,
    SeedPlanError,
    benchmark_seed,
    check_seeds,
    parse_seed_range,
    split_of,
)
from bufferx_o3d.train.data import build_sim_cache

ROOT = Path(__file__).resolve().parents[1]


def test_splits_are_disjoint_and_validation_is_tuning():
    covered = {}
    for split in SPLITS.values():
        for a, b in split.intervals:
            for s in range(a, b):
                assert s not in covered, f"seed {s} in {covered.get(s)} and {split.name}"
                covered[s] = split.name
    assert all(split_of(s) == "tuning" for s in VALIDATION_SEEDS)
    assert split_of(TRAIN.default) == "train" and split_of(TEST.default) == "test"
    assert split_of(TUNING.default) == "tuning"
    assert split_of(424242) is None and split_of(-1) is None


def test_ranges_are_checked_against_a_split():
    assert parse_seed_range("1000-1002", "train") == range(1000, 1003)
    assert parse_seed_range("5000") == range(5000, 5001)
    with pytest.raises(SeedPlanError, match="seed 5000 is a tuning seed"):
        parse_seed_range("4990-5010", "train")  # crosses into tuning at its boundary
    with pytest.raises(SeedPlanError, match="seed 9000 is a test seed"):
        parse_seed_range("9000-9001", "train")
    with pytest.raises(SeedPlanError, match="seed 1000 is a train seed"):
        parse_seed_range("900-1100", "tuning")
    with pytest.raises(ValueError, match="seed range"):
        parse_seed_range("a-b")
    with pytest.raises(ValueError, match="empty"):
        parse_seed_range("5-3")
    with pytest.raises(SeedPlanError, match="outside the seed plan"):
        check_seeds([20_000], "test", "x")


def test_benchmark_seed_defaults_to_the_test_split():
    assert benchmark_seed(None) == 9000
    assert benchmark_seed(None, "tuning") == 0
    assert benchmark_seed(9003) == 9003 and benchmark_seed(1, "tuning") == 1
    with pytest.raises(SeedPlanError, match="tuning seed"):
        benchmark_seed(0)  # decisions were taken on seed 0: it cannot be a test seed
    with pytest.raises(SeedPlanError, match="train seed"):
        benchmark_seed(1500, "tuning")
    with pytest.raises(SeedPlanError, match="test or tuning"):
        benchmark_seed(None, "train")


def test_the_cache_builder_refuses_tuning_and_test_seeds(tmp_path):
    for seed in (5000, 9000, 0):
        with pytest.raises(SeedPlanError, match="train seeds"):
            build_sim_cache("3dmatch-like", [seed], tmp_path, BufferXConfig())
    with pytest.raises(SeedPlanError, match="tuning seeds"):
        build_sim_cache("3dmatch-like", [9000], tmp_path, BufferXConfig(), split="tuning")
    assert not list(tmp_path.iterdir())  # refused before simulating anything


@pytest.mark.parametrize(
    "args, message",
    [
        (["--train-seeds", "9000-9010"], "test seed"),
        (["--train-seeds", "0-10"], "tuning seed"),
        (["--train-seeds", "1000-1010", "--val-seeds", "1500"], "train seed"),
        (["--train-seeds", "1000-1010", "--val-seeds", "9500"], "test seed"),
        (["--train-seeds", "1000-1010", "--val-seeds", "100"], "validation seeds"),
    ],
)
def test_bufferx_train_refuses_seeds_of_other_splits(tmp_path, args, message):
    result = CliRunner().invoke(app, ["train", "--out", str(tmp_path / "run"), "--cache", str(tmp_path / "c"), *args])
    assert result.exit_code == 2
    assert message in " ".join(result.output.split())
    assert not (tmp_path / "c").exists()


def test_bufferx_validate_and_benchmark_refuse_seeds_of_other_splits(tmp_path):
    r = CliRunner().invoke(app, ["validate", "--seeds", "9000-9001"])
    assert r.exit_code == 2 and "test seed" in " ".join(r.output.split())
    r = CliRunner().invoke(app, ["benchmark", "--seed", "0", "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "tuning seed" in r.output
    r = CliRunner().invoke(app, ["benchmark", "--split", "tuning", "--seed", "9000", "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "test seed" in r.output


def test_benchmark_scripts_default_to_test_seeds_and_refuse_others():
    script = ROOT / "benchmarks" / "speed.py"
    r = subprocess.run(
        [sys.executable, str(script), "--seed", "1"], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    assert r.returncode != 0 and "tuning seed" in r.stderr
    for name in ("baseline_voxel_costs", "device_throughput", "generalization", "large_input", "speed"):
        text = (ROOT / "benchmarks" / f"{name}.py").read_text()
        assert "add_benchmark_seed_arguments(ap)" in text and "seed_from_args(args)" in text, name
