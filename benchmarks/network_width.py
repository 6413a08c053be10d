"""CPU time per registration for patch-embedder widths (``PatchConfig.network_width``), same pairs, same process.

The time of a registration does not depend on the values of the weights, so every width runs with freshly
initialised networks; the widths take turns on each pair, so that a loaded machine slows them alike. Prints the
parameter count and the median total / descriptor / sampling time per width, and the ratio to width 1. Matching
accuracy and success need trained checkpoints of each width: ``bufferx benchmark --methods
bufferx@<width-1 checkpoint>,bufferx@<width-3 checkpoint>`` (docs/training.md).

    .venv/bin/python benchmarks/network_width.py --tuning --widths 1,2,3
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.registry import PAPER_DATASETS, get_suite
from bufferx_o3d.pipeline import BufferX
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args
from bufferx_o3d.weights import untrained_network


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--widths", default="1,3", help="comma-separated width multipliers (1: the bundled network)")
    ap.add_argument("--pairs", type=int, default=1, help="simulated pairs per dataset")
    ap.add_argument("--datasets", default=",".join(PAPER_DATASETS))
    ap.add_argument("--preset", default="accurate", help="registration preset")
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    seed = seed_from_args(args)
    torch.set_num_threads(1)
    widths = [int(w) for w in args.widths.split(",")]
    registrations, params = {}, {}
    for w in widths:
        cfg = BufferXConfig.preset(args.preset)
        cfg.patch.network_width = w
        net = untrained_network(cfg)
        params[w] = sum(p.numel() for p in net.parameters())
        registrations[w] = BufferX(cfg, network=net)
    rows: dict[int, list[dict]] = {w: [] for w in widths}
    warm = True
    for dataset in get_suite("sim", args.datasets.split(","), None, args.pairs, seed):
        for i in range(len(dataset)):
            pair = dataset.load(i)
            for w in widths:
                if warm:  # the first registration of a process pays for allocations and kernel selection
                    registrations[w].register(pair.source, pair.target)
            warm = False
            for w in widths:
                r = registrations[w].register(pair.source, pair.target)
                rows[w].append({"total": sum(r.timings.values()), **r.timings})
            print(
                f"{pair.pair_id}: " + ", ".join(f"width {w} {rows[w][-1]['total']:.2f} s" for w in widths), flush=True
            )
    base = np.median([r["total"] for r in rows[widths[0]]])
    print()
    print(f"Preset {args.preset}, seed {seed}, {len(rows[widths[0]])} pairs, one thread, untrained weights.")
    print()
    print(f"| width | parameters | median time / pair | descriptor | sampling | x width {widths[0]} |")
    print("|---:|---:|---:|---:|---:|---:|")
    for w in widths:
        med = {k: float(np.median([r[k] for r in rows[w]])) for k in ("total", "descriptor", "sampling")}
        print(
            f"| {w} | {params[w]:,} | {med['total']:.2f} s | {med['descriptor']:.2f} s | {med['sampling']:.2f} s | "
            f"{med['total'] / base:.2f}x |"
        )


if __name__ == "__main__":
    main()
