"""The pipelines' refinement methods (``bufferx_o3d.pipelines.refine``) from perturbed ground truth.

For each simulated pair of each preset, the start pose is the ground truth perturbed by a fixed translation and
rotation about random axes (5 cm / 3 deg indoors, 0.5 m / 3 deg outdoors); every method refines it with the
bootstrapped scale of the pair. Prints, per method and preset, the median RTE / RRE after refinement, the worst RTE
and the median time per pair, as a Markdown table (docs/pipelines.md, "Refinement").

    .venv/bin/python benchmarks/refinement_methods.py --tuning --pairs 6
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from bufferx_o3d.metrics import registration_error
from bufferx_o3d.pipelines.refine import PipelineRefinementConfig, refine_registration, small_gicp_available
from bufferx_o3d.pipelines.scale import compute_registration_scale
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args
from bufferx_o3d.sim import generate_pairs
from bufferx_o3d.transforms import perturb

PERTURBATION = {"3dmatch-like": (0.05, 3.0), "kitti-like": (0.5, 3.0)}  # metres, degrees
METHODS = ["gicp", "small_gicp", "point_to_plane", "kiss_icp", "point_to_point"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=6, help="simulated pairs per preset")
    ap.add_argument("--presets", default=",".join(PERTURBATION))
    ap.add_argument("--methods", default=",".join(METHODS))
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    seed = seed_from_args(args)
    torch.set_num_threads(1)
    methods = [m for m in args.methods.split(",") if m != "small_gicp" or small_gicp_available()]
    presets = args.presets.split(",")
    cells: dict[tuple[str, str], str] = {}
    before: dict[str, str] = {}
    for preset in presets:
        if preset not in PERTURBATION:
            raise SystemExit(f"unknown preset {preset!r}; choose from {sorted(PERTURBATION)}")
        pairs = generate_pairs(preset, args.pairs, seed)
        rng = np.random.default_rng(seed)
        starts = [perturb(p.T_gt, *PERTURBATION[preset], rng) for p in pairs]
        scales = [compute_registration_scale(p.source, p.target) for p in pairs]
        e0 = [registration_error(T, p.T_gt) for T, p in zip(starts, pairs)]
        before[preset] = f"{np.median([e.rte for e in e0]):.3f} m / {np.median([e.rre for e in e0]):.1f} deg"
        for method in methods:
            rte, rre, secs = [], [], []
            for pair, start, scale in zip(pairs, starts, scales):
                t = time.perf_counter()
                ref = refine_registration(
                    pair.source, pair.target, start, PipelineRefinementConfig(method=method), scale
                )
                secs.append(time.perf_counter() - t)
                err = registration_error(ref.transformation, pair.T_gt)
                rte.append(err.rte)
                rre.append(err.rre)
            cells[(method, preset)] = (
                f"{np.median(rte):.3f} m / {np.median(rre):.2f} deg, max {np.max(rte):.3f} m, {np.median(secs):.1f} s"
            )
            print(f"{preset} {method}: {cells[(method, preset)]}", flush=True)
    print()
    print(f"Seed {seed}, {args.pairs} pairs per preset, one thread.")
    print()
    print("| method | " + " | ".join(f"{p} (before {before[p]})" for p in presets) + " |")
    print("|---|" + "---|" * len(presets))
    for method in methods:
        print(f"| `{method}` | " + " | ".join(cells[(method, p)] for p in presets) + " |")


if __name__ == "__main__":
    main()
