"""Pairs per second of each preset on one device (CUDA when present, else CPU): the prepared GPU check.

Simulated pairs are generated first (on the CPU, not timed) and kept in memory; each preset then registers all of
them after one warm-up pair, and the table gives pairs/s, median time per stage and success. Run it on a GPU
machine as is; on a CPU it measures the CPU with all its threads.

    .venv/bin/python benchmarks/device_throughput.py --presets accurate,balanced,fast --pairs 3 --precisions auto,fp32
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.datasets.registry import get_suite
from bufferx_o3d.datasets.samples import load_shared_samples
from bufferx_o3d.hardware import choose_precision, machine_summary
from bufferx_o3d.metrics import score_registration
from bufferx_o3d.pipeline import STAGES, resolve_device
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="auto")
    ap.add_argument("--presets", default="accurate,balanced,fast")
    ap.add_argument("--datasets", default="3dmatch-like,kitti-like,scannetpp-faro-like,mit-like")
    ap.add_argument("--pairs", type=int, default=2, help="pairs per dataset (0: none)")
    ap.add_argument(
        "--real-samples", type=Path, default=None, help="also the real samples of this folder (shared/data)"
    )
    ap.add_argument(
        "--precisions", default="auto", help="comma-separated: auto (the default's choice here), bf16, fp32"
    )
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    args.seed = seed_from_args(args)
    device = resolve_device(args.device)
    pairs = [
        d.load(i)
        for d in (get_suite("sim", args.datasets.split(","), None, args.pairs, args.seed) if args.pairs > 0 else [])
        for i in range(args.pairs)
    ] + (load_shared_samples(args.real_samples) if args.real_samples else [])
    if not pairs:
        ap.error("no pairs: give --pairs > 0 or --real-samples")
    names = args.datasets if args.pairs else ""
    names += (", " if names else "") + (f"the real samples of {args.real_samples}" if args.real_samples else "")
    machine = machine_summary(device, choose_precision("auto", device))
    print(f"machine: {machine}; {len(pairs)} pairs from {names}")
    print("| preset | precision asked | ran in | pairs/s | median time [s] | success | " + " | ".join(STAGES) + " |")
    print("|---|---|---|---:|---:|---:|" + "---:|" * len(STAGES))
    for preset in args.presets.split(","):
        for precision in args.precisions.split(","):
            cfg = BufferXConfig.preset(preset).model_copy(update={"precision": precision})
            reg = BufferX(cfg, device=device)
            reg.register(pairs[0].source, pairs[0].target)  # warm-up (kernels, allocator)
            times, stages, ok = [], {k: [] for k in STAGES}, 0
            t_all = time.perf_counter()
            for p in pairs:
                t0 = time.perf_counter()
                r = reg.register(p.source, p.target)
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                times.append(time.perf_counter() - t0)
                for k in STAGES:
                    stages[k].append(r.timings.get(k, 0.0))
                ok += bool(r.success and score_registration(r.transformation, p.T_gt, p.criteria, p.info).success)
            wall = time.perf_counter() - t_all
            print(
                f"| {preset} | {precision} | {reg.precision} | {len(pairs) / wall:.2f} | {np.median(times):.2f} | "
                f"{ok}/{len(pairs)} | " + " | ".join(f"{np.median(stages[k]):.3f}" for k in STAGES) + " |"
            )


if __name__ == "__main__":
    main()
