"""The generalization benchmark from Python, printing every table of the report (success, errors, time, oracle).

Same run as ``bufferx benchmark``, plus ``--allow-untrained`` to exercise BUFFER-X with a random network before
trained weights exist (its numbers then measure only time and memory). Not run by the tests.

    OMP_NUM_THREADS=1 python benchmarks/generalization.py --pairs 5 --workers 2 --out runs/generalization
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bufferx_o3d.benchmark.methods import MethodOptions, parse_methods
from bufferx_o3d.benchmark.oracle import DEFAULT_VOXEL_GRID, parse_voxel_grid
from bufferx_o3d.benchmark.report import (
    error_table,
    oracle_table,
    ordered_datasets,
    ordered_methods,
    success_table,
    summarize,
    timing_table,
    write_report,
)
from bufferx_o3d.benchmark.runner import BenchmarkSettings, run_benchmark
from bufferx_o3d.datasets.registry import PAPER_DATASETS, get_suite
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="sim")
    ap.add_argument("--root", type=Path)
    ap.add_argument("--datasets", default=",".join(PAPER_DATASETS))
    ap.add_argument("--methods", default="all")
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--calibration-pairs", type=int, default=2)
    ap.add_argument("--voxel-grid", default=",".join(f"{v:g}" for v in DEFAULT_VOXEL_GRID))
    ap.add_argument("--max-points", type=int, default=MethodOptions().baseline_max_points)
    ap.add_argument("--ransac-iterations", type=int, default=50_000)
    ap.add_argument("--engine", default="process")
    ap.add_argument("--workers", type=int, default=2)
    add_benchmark_seed_arguments(ap)
    ap.add_argument("--allow-untrained", action="store_true")
    ap.add_argument("--out", type=Path, default=Path("runs/generalization"))
    args = ap.parse_args()
    args.seed = seed_from_args(args)
    settings = BenchmarkSettings(
        methods=tuple(parse_methods(args.methods)),
        options=MethodOptions(
            baseline_max_points=args.max_points,
            ransac_iterations=args.ransac_iterations,
            seed=args.seed,
            allow_untrained=args.allow_untrained,
        ),
        pairs_per_dataset=args.pairs,
        calibration_pairs=args.calibration_pairs,
        voxel_grid=parse_voxel_grid(args.voxel_grid),
        engine=args.engine,
        workers=args.workers,
    )
    datasets = get_suite(args.suite, args.datasets.split(","), args.root, args.pairs, args.seed)
    run = run_benchmark(datasets, settings, args.out)
    write_report(args.out, run.records, run.oracle, run.meta)
    summary = summarize(run.records)
    names, methods = ordered_datasets(run.records), ordered_methods(run.records)
    for title, table in (
        ("Success rate [%]", success_table(summary, names, methods)),
        ("RTE [cm] / RRE [deg] on successes", error_table(summary, names, methods)),
        ("Time per pair and memory", timing_table(run.records, methods)),
        ("Oracle voxel sizes", oracle_table(run.oracle)),
    ):
        print(f"\n## {title}\n\n{table}")
    for key, why in run.unavailable.items():
        print(f"\n{key} not run: {why}")
    print(f"\nwall time {run.meta['wall_time_s'] / 60:.1f} min; report in {args.out / 'report.md'}")


if __name__ == "__main__":
    main()
