"""``bufferx train``: build the simulator patch-pair cache and run the two-stage training.

The default weights, from nothing (every simulated sensor family; resumable: rerun to continue)::

    bufferx train

The single-domain paper-protocol weights (``weights="sim3dmatch"``)::

    bufferx train --preset 3dmatch-like --desc-steps 6000 --pose-steps 900 --train-seeds 1000-1060 --out runs/sim3dmatch

GPU (larger batch, the cache built by background workers)::

    bufferx train --batch-size 512 --device cuda --cache-workers 8 --out runs/weights-v2-gpu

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


class InlineCache:
    """The trainer's shard source: training shards on a schedule in steps (not seconds), so that the data a step
    sees depends on the command alone: ``min_shards`` before the first step, then one more every
    ``steps_per_shard`` of the ``desc_steps`` steps of stage Desc, in :func:`~bufferx_o3d.train.mixture.shard_plan`
    order, until the plan is built. A shard that is owed and missing is built when asked for, in the training
    process (a resumed run rebuilds what its steps had seen); building is not counted as training.
    """

    def __init__(
        self,
        presets,
        seeds,
        folder: Path,
        config,
        min_shards: int,
        steps_per_shard: int,
        desc_steps: int = 10**9,
        log=None,
    ) -> None:
        from .mixture import shard_plan

        self.plan = shard_plan(presets, seeds)
        self.folder, self.config, self.log = folder, config, log
        self.min_shards, self.steps_per_shard, self.desc_steps = min_shards, steps_per_shard, desc_steps
        self.seconds = 0.0
        self.failed: set[tuple[str, int]] = set()  # scenes the simulator could not make (skipped, not retried)

    def owed(self, step: int, stage: int = 0) -> int:
        """Shards of the plan the pool should hold at ``step`` (stage Pose, which starts at step ``desc_steps``,
        keeps what stage Desc ended with)."""
        desc = min(step, self.desc_steps)
        extra = desc // self.steps_per_shard if self.steps_per_shard > 0 else 0
        return min(len(self.plan), self.min_shards + extra)

    def shards(self, step: int, stage: int) -> list[Path]:
        """The shard files owed at ``step``, in plan order, built first where missing (scenes the simulator could
        not make are left out)."""
        from .mixture import shard_path

        count = self.owed(step, stage)
        self.build_until(count)
        paths = [shard_path(self.folder, p, s) for p, s in self.plan[:count] if (p, s) not in self.failed]
        return [p for p in paths if p.exists()]

    def build_until(self, count: int) -> None:
        from .mixture import build_mixture_cache, shard_path

        todo = [
            (p, s)
            for p, s in self.plan[:count]
            if (p, s) not in self.failed and not shard_path(self.folder, p, s).exists()
        ]
        for preset, seed in todo:
            t0 = time.monotonic()
            if not build_mixture_cache([preset], [seed], self.folder, self.config, on_shard=self._report):
                self.failed.add((preset, seed))
                if self.log is not None:
                    self.log(f"{preset} seed {seed}: the simulator could not make this scene; skipped")
            self.seconds += time.monotonic() - t0

    def _report(self, path: Path, seconds: float) -> None:
        if self.log is not None:
            self.log(f"cached {path.name} in {seconds:.0f}s")


def _command_line() -> str:
    """How this run was started, as ``bufferx train ...`` (from the ``bufferx`` CLI or ``python -m``)."""
    args = sys.argv[1:]
    if args and args[0] == "train":
        args = args[1:]
    return " ".join(["bufferx", "train", *(shlex.quote(a) for a in args)])


def train(
    preset: str = typer.Option(
        "all-sensors",
        help="training mixture (all-sensors: every simulated sensor family) "
        "or one simulator preset (3dmatch-like: the paper's protocol)",
    ),
    desc_steps: int = typer.Option(
        16_000, min=1, help="optimizer steps of stage Desc (the patch embedder); a rerun with the same --out continues"
    ),
    pose_steps: int = typer.Option(4_000, min=1, help="optimizer steps of stage Pose (the 3DCCN)"),
    out: Path = typer.Option(
        Path("runs/weights-v2"), help="run folder: last.pt (resume state), log.jsonl, bufferx.pt, model-card.md"
    ),
    cache: Path = typer.Option(
        Path("cache"),
        help="patch-pair cache root: <cache>/<preset>/{train,val}, one .npz shard per preset and scene seed",
    ),
    device: str = typer.Option("auto", help="cpu, cuda or auto"),
    resume: bool = typer.Option(True, help="continue from out/last.pt when it exists"),
    train_seeds: str = typer.Option(
        "1000-1019",
        help="simulator seeds for training scenes (train split, 1000-4999); each seed gives one shard per preset",
    ),
    val_seeds: str = typer.Option("5000", help="simulator seeds for validation patch pairs (5000-5999)"),
    val_pairs_per_seed: int = typer.Option(2, min=1, help="scan pairs per preset and validation seed"),
    min_shards: int = typer.Option(14, help="training shards to build before the first step"),
    steps_per_shard: int = typer.Option(
        60,
        min=0,
        help="one more shard every this many steps of stage Desc (0: none beyond --min-shards unless --cache-workers)",
    ),
    cache_workers: int = typer.Option(
        0,
        help="background processes building the rest of the plan while "
        "training (data then depends on timing; 0 on a shared CPU)",
    ),
    batch_size: int = typer.Option(256, help="positive patch pairs per step"),
    validation_pairs: int = typer.Option(1024, min=2, help="fixed validation patch pairs of the training curve"),
    width: int = typer.Option(
        1,
        min=1,
        max=8,
        help="width multiplier of the patch embedder (1: ~0.1 M parameters; 3: ~0.8 M); keep it when resuming",
    ),
    threads: int = typer.Option(1, help="torch CPU threads (1 holds up best on a shared 2-core machine)"),
    precision: str = typer.Option(
        "auto",
        help="auto: bf16 autocast where the hardware runs bf16 natively (AVX512-BF16 / AMX CPUs, bf16 CUDA "
        "devices), fp32 elsewhere; or bf16 / fp32",
    ),
    seed: int = typer.Option(0, help="initialisation and batch-sampling seed"),
    ship: Optional[Path] = typer.Option(None, help="copy the final checkpoint here (e.g. the bundled weights path)"),
) -> None:
    """Train BUFFER-X (stage Desc, then stage Pose) on simulated pairs; resumable, with a budget in steps.

    With no options this runs the default weights' recipe from nothing: the all-sensors cache, both stages,
    the checkpoint with its metadata and the generated model card. Rerunning the same command continues
    an interrupted run (cache and training alike).
    """
    import torch

    from ..pipeline import resolve_device
    from .mixture import build_mixture_cache, mixture_presets, shard_plan, training_config
    from .model_card import write_model_card
    from .trainer import Trainer, TrainSettings

    try:
        presets = mixture_presets(preset)
        train_range = parse_seed_range(train_seeds, "train", "bufferx train --train-seeds")
        val_range = parse_seed_range(val_seeds, "tuning", "bufferx train --val-seeds")
        if val_range.start not in VALIDATION_SEEDS or val_range.stop - 1 not in VALIDATION_SEEDS:
            raise SeedPlanError(
                f"--val-seeds must lie in the validation seeds {VALIDATION_SEEDS.start}-{VALIDATION_SEEDS.stop - 1}"
            )
        if precision not in ("auto", "bf16", "fp32"):
            raise ValueError(f"--precision must be auto, bf16 or fp32, not {precision!r}")
        plan = shard_plan(presets, train_range)
        if min_shards < 1 or min_shards > len(plan):
            raise ValueError(f"--min-shards must lie in [1, {len(plan)}] (presets x train seeds)")
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    dev = resolve_device(device)
    torch.set_num_threads(threads)
    config = training_config(width)
    train_dir, val_dir = cache / preset / "train", cache / preset / "val"
    t0 = time.monotonic()

    def say(text: str) -> None:
        typer.echo(f"[{time.monotonic() - t0:.0f}s] {text}")

    build_mixture_cache(
        presets,
        val_range,
        val_dir,
        config,
        split="tuning",
        pairs_per_seed=val_pairs_per_seed,
        repeats=1,
        on_shard=lambda p, sec: say(f"cached validation {p.name} in {sec:.0f}s"),
    )
    inline = InlineCache(
        presets,
        train_range,
        train_dir,
        config,
        min_shards,
        steps_per_shard if cache_workers == 0 else 0,
        desc_steps=desc_steps,
        log=say,
    )
    if cache_workers > 0:  # the workers build the rest; the trainer takes their shards as they appear
        inline.build_until(min_shards)
    workers = _start_workers(plan[min_shards:], train_dir, cache_workers) if cache_workers > 0 else []
    settings = TrainSettings(
        desc_steps=desc_steps,
        pose_steps=pose_steps,
        batch_size=batch_size,
        threads=threads,
        precision=precision,
        seed=seed,
        device=str(dev),
        validation_pairs=validation_pairs,
    )
    meta = {
        "preset": preset,
        "presets": list(presets),
        "train_seeds": [train_range.start, train_range.stop - 1],
        "val_seeds": [val_range.start, val_range.stop - 1],
        "test_seeds_from": TEST.intervals[0][0],
        "seed_plan": "bufferx_o3d.seeds: train 1000-4999, tuning 0-999 and 5000-8999, test 9000-9999",
        "cache": {
            "pairs_per_seed": 4,
            "repeats": 2,
            "num_keypoints": 128,
            "min_shards": min_shards,
            "steps_per_shard": inline.steps_per_shard,
            "cache_workers": cache_workers,
            "planned_shards": len(plan),
            "val_pairs_per_seed": val_pairs_per_seed,
        },
        "command": _command_line(),
    }

    def stop_workers(stage: str = "") -> None:  # more data only helps stage Desc
        for p in workers:
            if p.is_alive():
                p.terminate()
            p.join()

    try:
        trainer = Trainer(
            config,
            settings,
            train_dir,
            out,
            val_dir,
            resume=resume,
            meta=meta,
            shard_source=inline.shards if cache_workers == 0 else None,
        )
        final = trainer.run(on_stage_done=stop_workers)
    finally:
        stop_workers()
    typer.echo(f"trained networks: {final}")
    card = write_model_card(final, out / "log.jsonl", out / "model-card.md")
    typer.echo(f"model card: {card}")
    if ship is not None:
        ship.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(final, ship)
        typer.echo(f"copied to {ship}")


def _cache_worker(plan: list[tuple[str, int]], folder: str) -> None:
    import torch

    from .mixture import build_mixture_cache, training_config

    torch.set_num_threads(1)
    for preset, seed in plan:
        build_mixture_cache([preset], [seed], folder, training_config())


def _start_workers(plan: list[tuple[str, int]], folder: Path, workers: int) -> list[mp.Process]:
    ctx = mp.get_context("spawn")
    procs = [
        ctx.Process(target=_cache_worker, args=(plan[i::workers], str(folder)), daemon=True) for i in range(workers)
    ]
    for p in procs:
        p.start()
    return procs


def validate(
    weights: Optional[Path] = typer.Option(None, help="checkpoint to check (default: the bundled weights)"),
    preset: str = typer.Option("3dmatch-like", help="simulator preset of the held-out pairs"),
    seeds: str = typer.Option("5002-5006", help="held-out simulator seeds (tuning split, never training or test)"),
    pairs_per_seed: int = typer.Option(4, help="pairs drawn per seed"),
    fpfh_voxels: str = typer.Option("0.025,0.05,0.075", help="voxel sizes tried for FPFH + RANSAC"),
    pairs_cache: Optional[Path] = typer.Option(None, help="folder keeping the generated pairs (seedNNNNN.npz)"),
    real_pair: Optional[Path] = typer.Option(None, help="folder with source.ply, target.ply, gt.txt (3DMatch layout)"),
    real_data: Optional[Path] = typer.Option(
        None,
        help="folder of the real samples (../shared/data): matching figures and registration of its 3DMatch pair "
        "and KITTI scans 5 -> 0",
    ),
    device: str = typer.Option("auto", help="cpu, cuda or auto"),
    out: Optional[Path] = typer.Option(None, help="write the full report here (JSON)"),
) -> None:
    """Held-out check of trained weights: matching inlier ratio, yaw accuracy, registration success vs FPFH.

    ``--pairs-per-seed 0`` skips the simulated pairs (e.g. to check only ``--real-data``)."""
    import json

    import numpy as np

    from ..config import BufferXConfig
    from ..datasets.samples import load_shared_samples
    from ..io import read_point_cloud
    from ..pipeline import BufferX
    from .validate import compare_registration, held_out_pairs, matching_metrics, real_sample_report

    config = BufferXConfig()
    model = BufferX(config, device=device, weights=weights)
    voxels = [float(v) for v in fpfh_voxels.split(",")]
    try:
        seed_range = parse_seed_range(seeds, "tuning", "bufferx validate --seeds")
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    if pairs_per_seed < 0:
        raise typer.BadParameter(f"--pairs-per-seed must be 0 or more, got {pairs_per_seed}")
    pairs = held_out_pairs(preset, seed_range, pairs_per_seed, pairs_cache) if pairs_per_seed else []
    report: dict = {"weights": str(weights or "bundled"), "preset": preset, "seeds": seeds, "pairs": len(pairs)}
    if pairs:
        match = [matching_metrics(model.net, config, p.source, p.target, p.T_gt, seed=i) for i, p in enumerate(pairs)]
        report["matching"] = {k: float(np.nanmean([m[k] for m in match])) for k in match[0]}
        typer.echo(f"matching on {len(pairs)} held-out pairs: {report['matching']}")
        report["registration"] = compare_registration(model, pairs, pairs[0].rte, pairs[0].rre, voxels, log=typer.echo)
    if real_data is not None:
        try:
            samples = load_shared_samples(real_data)
        except FileNotFoundError as exc:
            raise typer.BadParameter(str(exc)) from None
        if not samples:
            raise typer.BadParameter(f"{real_data} holds neither 3dmatch_pair/ nor kitti00_seq/")
        report["real_data"] = {p.dataset: real_sample_report(model, p) for p in samples}
        for name, r in report["real_data"].items():
            typer.echo(f"{name}: {r}")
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
