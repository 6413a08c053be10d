"""``bufferx train``: build the simulator patch-pair cache and run the two-stage training.

CPU (2 cores, ~95 minutes)::

    bufferx train --preset 3dmatch-like --minutes 95 --out runs/train

GPU (one command, larger batch, longer)::

    bufferx train --preset 3dmatch-like --minutes 240 --batch-size 512 --device cuda --cache-workers 8 --out runs/train_gpu

Seeds follow the plan in :mod:`bufferx_o3d.seeds`: training scenes come from ``--train-seeds``
(training split, 1000-4999), the validation patch pairs from ``--val-seeds`` (validation seeds
5000-5999 of the tuning split); tuning and test seeds are refused for training.
"""

from __future__ import annotations

import multiprocessing as mp
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Optional

import typer

from ..seeds import TEST, VALIDATION_SEEDS, SeedPlanError, parse_seed_range


def _cache_worker(preset: str, seeds: list[int], folder: str) -> None:
    import torch

    from ..config import BufferXConfig
    from .data import build_sim_cache

    torch.set_num_threads(1)
    build_sim_cache(preset, seeds, folder, BufferXConfig())


def _start_workers(preset: str, seeds: list[int], folder: Path, workers: int) -> list[mp.Process]:
    ctx = mp.get_context("spawn")
    procs = [
        ctx.Process(target=_cache_worker, args=(preset, seeds[i::workers], str(folder)), daemon=True)
        for i in range(workers)
    ]
    for p in procs:
        p.start()
    return procs


def train(
    preset: str = typer.Option("3dmatch-like", help="simulator preset to train on (zero-shot: one domain)"),
    minutes: float = typer.Option(95.0, help="wall-clock budget for both stages"),
    out: Path = typer.Option(Path("runs/train"), help="run folder: last.pt (resume state), log.jsonl, bufferx.pt"),
    cache: Path = typer.Option(Path("cache"), help="patch-pair cache root (one .npz shard per scene seed)"),
    device: str = typer.Option("auto", help="cpu, cuda or auto"),
    resume: bool = typer.Option(True, help="continue from out/last.pt when it exists"),
    train_seeds: str = typer.Option("1000-1999", help="simulator seeds for training scenes"),
    val_seeds: str = typer.Option("5000-5001", help="simulator seeds for validation patch pairs"),
    min_shards: int = typer.Option(8, help="training shards to build before the first step"),
    cache_workers: int = typer.Option(1, help="background processes adding shards while training"),
    batch_size: int = typer.Option(256, help="positive patch pairs per step"),
    desc_share: float = typer.Option(0.75, help="share of the budget for stage Desc (the rest: Pose)"),
    threads: int = typer.Option(1, help="torch CPU threads (1 holds up best on a shared 2-core machine)"),
    bf16: bool = typer.Option(True, help="bf16 autocast (AMX on CPU)"),
    seed: int = typer.Option(0, help="initialisation and batch-sampling seed"),
    ship: Optional[Path] = typer.Option(None, help="copy the final checkpoint here (e.g. the bundled weights path)"),
) -> None:
    """Train BUFFER-X (stage Desc, then stage Pose) on simulated pairs; resumable and time-budgeted."""
    import torch

    from ..config import BufferXConfig
    from ..pipeline import resolve_device
    from .data import build_sim_cache
    from .trainer import Trainer, TrainSettings

    try:
        train_range = parse_seed_range(train_seeds, "train", "bufferx train --train-seeds")
        val_range = parse_seed_range(val_seeds, "tuning", "bufferx train --val-seeds")
        if val_range.start not in VALIDATION_SEEDS or val_range.stop - 1 not in VALIDATION_SEEDS:
            raise SeedPlanError(
                f"--val-seeds must lie in the validation seeds {VALIDATION_SEEDS.start}-{VALIDATION_SEEDS.stop - 1}"
            )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    if min_shards < 1 or min_shards > len(train_range):
        raise typer.BadParameter(f"min_shards must lie in [1, {len(train_range)}]")
    dev = resolve_device(device)
    torch.set_num_threads(threads)
    config = BufferXConfig()
    train_dir, val_dir = cache / preset / "train", cache / preset / "val"
    t0 = time.monotonic()
    build_sim_cache(preset, val_range, val_dir, config, split="tuning")
    seeds = list(train_range)
    build_sim_cache(
        preset,
        seeds[:min_shards],
        train_dir,
        config,
        on_shard=lambda p: typer.echo(f"[{time.monotonic() - t0:.0f}s] cached {p.name}"),
    )
    workers = _start_workers(preset, seeds[min_shards:], train_dir, cache_workers) if cache_workers > 0 else []
    settings = TrainSettings(
        minutes=minutes,
        desc_share=desc_share,
        batch_size=batch_size,
        threads=threads,
        bf16=bf16,
        seed=seed,
        device=str(dev),
    )
    meta = {
        "preset": preset,
        "train_seeds": [train_range.start, train_range.stop - 1],
        "val_seeds": [val_range.start, val_range.stop - 1],
        "test_seeds_from": TEST.intervals[0][0],
        "seed_plan": "bufferx_o3d.seeds: train 1000-4999, tuning 0-999 and 5000-8999, test 9000-9999",
        "command": "bufferx train " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
    }

    def stop_workers(stage: str = "") -> None:  # more data only helps stage Desc
        for p in workers:
            if p.is_alive():
                p.terminate()
            p.join()

    try:
        final = Trainer(config, settings, train_dir, out, val_dir, resume=resume, meta=meta).run(
            on_stage_done=stop_workers
        )
    finally:
        stop_workers()
    typer.echo(f"trained networks: {final}")
    if ship is not None:
        ship.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(final, ship)
        typer.echo(f"copied to {ship}")


def validate(
    weights: Optional[Path] = typer.Option(None, help="checkpoint to check (default: the bundled weights)"),
    preset: str = typer.Option("3dmatch-like", help="simulator preset of the held-out pairs"),
    seeds: str = typer.Option("5002-5006", help="held-out simulator seeds (tuning split, never training or test)"),
    pairs_per_seed: int = typer.Option(4, help="pairs drawn per seed"),
    fpfh_voxels: str = typer.Option("0.025,0.05,0.075", help="voxel sizes tried for FPFH + RANSAC"),
    pairs_cache: Optional[Path] = typer.Option(None, help="folder keeping the generated pairs (seedNNNNN.npz)"),
    real_pair: Optional[Path] = typer.Option(None, help="folder with source.ply, target.ply, gt.txt (3DMatch layout)"),
    device: str = typer.Option("auto", help="cpu, cuda or auto"),
    out: Optional[Path] = typer.Option(None, help="write the full report here (JSON)"),
) -> None:
    """Held-out check of trained weights: matching inlier ratio, yaw accuracy, registration success vs FPFH."""
    import json

    import numpy as np

    from ..config import BufferXConfig
    from ..io import read_point_cloud
    from ..pipeline import BufferX
    from .validate import compare_registration, held_out_pairs, matching_metrics

    config = BufferXConfig()
    model = BufferX(config, device=device, weights=weights)
    voxels = [float(v) for v in fpfh_voxels.split(",")]
    try:
        seed_range = parse_seed_range(seeds, "tuning", "bufferx validate --seeds")
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    pairs = held_out_pairs(preset, seed_range, pairs_per_seed, pairs_cache)
    report: dict = {"weights": str(weights or "bundled"), "preset": preset, "seeds": seeds, "pairs": len(pairs)}
    match = [matching_metrics(model.net, config, p.source, p.target, p.T_gt, seed=i) for i, p in enumerate(pairs)]
    report["matching"] = {k: float(np.nanmean([m[k] for m in match])) for k in match[0]}
    typer.echo(f"matching on {len(pairs)} held-out pairs: {report['matching']}")
    report["registration"] = compare_registration(model, pairs, pairs[0].rte, pairs[0].rre, voxels, log=typer.echo)
    if real_pair is not None:
        src, tgt = read_point_cloud(real_pair / "source.ply"), read_point_cloud(real_pair / "target.ply")
        T = np.loadtxt(real_pair / "gt.txt")
        report["real_pair"] = {
            "at_bootstrap_voxel": matching_metrics(model.net, config, src, tgt, T),
            "fpfh_at_0.05": matching_metrics(model.net, config, src, tgt, T, fpfh_voxel=0.05),
        }
        typer.echo(f"real pair: {report['real_pair']}")
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=1))
        typer.echo(f"report: {out}")


if __name__ == "__main__":
    typer.run(train)
