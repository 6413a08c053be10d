"""Peak memory and time of one registration on a very large pair (bounded resources).

Builds a pair of N-point clouds (default 5 million each) from a simulated FARO-like station pair,
densified with jittered copies, registers it with the bundled weights and prints a table: points, peak
RSS of this process, wall time per stage, and the error against the ground truth.

    .venv/bin/python benchmarks/large_input.py --points 5000000
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from bufferx_o3d import BufferX, BufferXConfig
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args
from bufferx_o3d.sim import generate_pairs
from bufferx_o3d.transforms import rotation_error, translation_error


def densify(points: np.ndarray, n: int, rng: np.random.Generator, jitter: float) -> np.ndarray:
    reps = int(np.ceil(n / len(points)))
    dense = np.repeat(points, reps, axis=0)[:n]
    return dense + rng.normal(scale=jitter, size=dense.shape)


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # Linux reports KiB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=5_000_000)
    ap.add_argument("--preset", default="scannetpp-faro-like")
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    args.seed = seed_from_args(args)
    rng = np.random.default_rng(args.seed)
    pair = generate_pairs(args.preset, 1, args.seed)[0]
    src = densify(pair.source, args.points, rng, 0.002)
    tgt = densify(pair.target, args.points, rng, 0.002)
    base = peak_rss_gib()
    t0 = time.perf_counter()
    res = BufferX(BufferXConfig()).register(src, tgt)
    wall = time.perf_counter() - t0
    T = res.transformation
    rte, rre = translation_error(T, pair.T_gt), rotation_error(T, pair.T_gt)
    print("| points per cloud | peak RSS [GiB] (before registering) | wall [s] | success | RTE [m] | RRE [deg] |")
    print("|---|---|---|---|---|---|")
    print(
        f"| {args.points:,} | {peak_rss_gib():.2f} ({base:.2f}) | {wall:.1f} | {res.success} | {rte:.3f} | {rre:.2f} |"
    )
    print("stages: " + ", ".join(f"{k} {v:.1f}s" for k, v in res.timings.items()))


if __name__ == "__main__":
    main()
