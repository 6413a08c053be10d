"""``bufferx benchmark``: run the generalization benchmark and write its report."""

from __future__ import annotations

import os
import shlex
from pathlib import Path
from typing import Optional

import typer

from bufferx_o3d.benchmark.methods import MethodOptions, parse_methods
from bufferx_o3d.benchmark.oracle import DEFAULT_VOXEL_GRID, parse_voxel_grid
from bufferx_o3d.benchmark.report import (
    ordered_datasets,
    ordered_methods,
    speed_table,
    success_table,
    summarize,
    write_report,
)
from bufferx_o3d.benchmark.runner import ENGINES, BenchmarkSettings, run_benchmark
from bufferx_o3d.datasets.registry import HETERO_DATASETS, PAPER_DATASETS, SUITES, get_suite
from bufferx_o3d.seeds import benchmark_seed
from bufferx_o3d.weights import resolve_weights


def parse_datasets(text: str) -> list[str]:
    """``'all'`` (the paper's eleven), ``'all+hetero'`` (plus the heterogeneous-sensor sets) or a comma list."""
    if text.strip() == "all":
        return list(PAPER_DATASETS)
    if text.strip() == "all+hetero":
        return list(PAPER_DATASETS + HETERO_DATASETS)
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ValueError("no datasets given")
    return names


def benchmark(
    suite: str = typer.Option("sim", help=f"{' | '.join(SUITES)}: simulated mirrors, or files under --root"),
    pairs_per_dataset: int = typer.Option(5, min=1, help="test pairs per dataset"),
    methods: str = typer.Option(
        "all",
        help="'all' (Table 1's methods), 'speed' (the BUFFER-X presets and the tuned "
        "baselines) or a comma list, e.g. bufferx,fpfh-ransac,fpfh-ransac+oracle",
    ),
    out: Path = typer.Option(Path("runs/benchmark"), help="output folder (resumed when it holds a run)"),
    engine: str = typer.Option("process", help=f"{' | '.join(ENGINES)}"),
    workers: int = typer.Option(os.cpu_count() or 1, min=1, help="parallel workers (one thread each)"),
    datasets: str = typer.Option("all", help="'all' (the paper's 11), 'all+hetero', or a comma list"),
    root: Optional[Path] = typer.Option(None, help="real suite: folder with one sub-folder per dataset"),
    speed: bool = typer.Option(
        False,
        help="timing run: one worker and a warm-up per method, so the times "
        "per stage are not skewed by parallel work or start-up",
    ),
    seed: Optional[int] = typer.Option(
        None,
        help="seed of the simulated pairs and of every method (default: the split's first seed, 9000 for test, 0 "
        "for tuning)",
    ),
    split: str = typer.Option(
        "test",
        help="test: the seeds reported figures come from (9000-9999); tuning: the seeds decisions are taken on "
        "(0-999, 5000-8999)",
    ),
    calibration_pairs: int = typer.Option(
        2, min=0, help="pairs per dataset held out for the oracle voxel sweep (never tested)"
    ),
    voxel_grid: str = typer.Option(
        ",".join(f"{v:g}" for v in DEFAULT_VOXEL_GRID), help="voxel sizes of the oracle sweep, in metres"
    ),
    default_voxel: float = typer.Option(0.05, help="the baselines' fixed voxel size in metres (Open3D tutorial)"),
    ransac_iterations: int = typer.Option(50_000, min=1, help="RANSAC iterations (paper: 50k)"),
    baseline_max_points: int = typer.Option(
        20_000, min=0, help="baselines keep at most this many points per cloud after voxelization (0: all)"
    ),
    weights: Optional[Path] = typer.Option(
        None, help="BUFFER-X checkpoint file or bundled name (sim3dmatch; default: the bundled weights)"
    ),
    resume: bool = typer.Option(True, help="skip pairs already scored in --out"),
) -> None:
    """Success rate, RTE and RRE of BUFFER-X and the baselines on the benchmark datasets (Table 1).

    Exit codes: 0 done, 2 bad input (errors go to stderr on one line).
    """
    from rich.console import Console
    from rich.markdown import Markdown

    console = Console()
    try:
        seed = benchmark_seed(seed, split)
        if weights is not None:
            weights = resolve_weights(weights)
            if not weights.is_file():
                raise FileNotFoundError(f"weights file not found: {weights}")
        settings = BenchmarkSettings(
            methods=tuple(parse_methods(methods)),
            options=MethodOptions(
                default_voxel=default_voxel,
                baseline_max_points=baseline_max_points,
                ransac_iterations=ransac_iterations,
                seed=seed,
                weights=None if weights is None else str(weights),
            ),
            pairs_per_dataset=pairs_per_dataset,
            calibration_pairs=calibration_pairs,
            voxel_grid=parse_voxel_grid(voxel_grid),
            engine=engine,
            workers=1 if speed else workers,
            warmup=speed,
        )
        suite_sets = get_suite(suite, parse_datasets(datasets), root, pairs_per_dataset, seed)
        run = run_benchmark(suite_sets, settings, out, resume=resume)
    except (ValueError, FileNotFoundError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    for key, why in run.unavailable.items():
        console.print(f"[yellow]{key} skipped:[/yellow] {why}")
    if not run.records:
        typer.echo("error: nothing was scored (no method could run)", err=True)
        raise typer.Exit(2)
    args = {
        "suite": suite,
        "pairs-per-dataset": pairs_per_dataset,
        "methods": methods,
        "datasets": datasets,
        "engine": engine,
        "workers": settings.workers,
        "out": out,
        "split": split,
        "seed": seed,
        "calibration-pairs": calibration_pairs,
        "voxel-grid": voxel_grid,
        "default-voxel": default_voxel,
        "ransac-iterations": ransac_iterations,
        "baseline-max-points": baseline_max_points,
    }
    for key, value in (("root", root), ("weights", weights)):
        if value is not None:
            args[key] = value
    command = shlex.join(
        ["bufferx", "benchmark", *[x for k, v in args.items() for x in (f"--{k}", str(v))]]
        + (["--speed"] if speed else [])
    )
    files = write_report(out, run.records, run.oracle, run.meta, command=command)
    summary = summarize(run.records)
    console.print(Markdown(success_table(summary, ordered_datasets(run.records), ordered_methods(run.records))))
    if speed:
        console.print(Markdown(speed_table(run.records, ordered_methods(run.records))))
    console.print(f"wall time {run.meta['wall_time_s'] / 60:.1f} min; report: {files['markdown']}")
