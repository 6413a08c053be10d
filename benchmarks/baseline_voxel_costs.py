"""Time and success of each baseline at each voxel of the oracle grid, one simulated pair per dataset.

Prints one Markdown table (seconds per registration, x when it failed) that shows what the oracle sweep costs
and where each baseline works. Not run by the tests.

    OMP_NUM_THREADS=1 python benchmarks/baseline_voxel_costs.py --datasets kitti,3dmatch --max-points 20000
"""

from __future__ import annotations

import argparse
import importlib.util
import time

from bufferx_o3d.benchmark.methods import BASELINES, MethodOptions, build_method, parse_method
from bufferx_o3d.benchmark.oracle import DEFAULT_VOXEL_GRID, parse_voxel_grid
from bufferx_o3d.benchmark.runner import use_single_thread
from bufferx_o3d.datasets.registry import PAPER_DATASETS, display_name, sim_preset
from bufferx_o3d.datasets.sim import SimDataset
from bufferx_o3d.metrics import score_registration
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--datasets", default=",".join(PAPER_DATASETS))
    ap.add_argument("--voxel-grid", default=",".join(f"{v:g}" for v in DEFAULT_VOXEL_GRID))
    ap.add_argument("--max-points", type=int, default=MethodOptions().baseline_max_points)
    ap.add_argument("--ransac-iterations", type=int, default=50_000)
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    args.seed = seed_from_args(args)
    use_single_thread()
    grid = parse_voxel_grid(args.voxel_grid)
    options = MethodOptions(
        baseline_max_points=args.max_points, ransac_iterations=args.ransac_iterations, seed=args.seed
    )
    bases = [b for b in BASELINES if b != "kiss-matcher" or importlib.util.find_spec("kiss_matcher")]
    print("| dataset | points | " + " | ".join(f"{b} @ {v:g}" for b in bases for v in grid) + " |")
    print("|---|---:|" + "---:|" * (len(bases) * len(grid)))
    for name in args.datasets.split(","):
        t0 = time.perf_counter()
        pair = SimDataset(sim_preset(name), 1, args.seed)[0]
        made = time.perf_counter() - t0
        cells = []
        for b in bases:
            for v in grid:
                method = build_method(parse_method(b), options, v)
                t0 = time.perf_counter()
                result = method.register(pair.source, pair.target)
                dt = time.perf_counter() - t0
                ok = (
                    result.found
                    and score_registration(result.transformation, pair.T_gt, pair.criteria, pair.info).success
                )
                cells.append(f"{dt:.1f}" + ("" if ok else " x"))
        print(
            f"| {display_name(pair.dataset)} ({made:.0f} s to make) | {len(pair.source)}/{len(pair.target)} | "
            + " | ".join(cells)
            + " |",
            flush=True,
        )


if __name__ == "__main__":
    main()
