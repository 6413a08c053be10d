"""Why registrations fail: true matches, the consensus's choice and the dense overlap of the estimate vs ground truth.

Per pair: the mutual matches of all scales, how many of them are true (ground truth maps the source keypoint
within the solver's inlier distance of its partner), the consensus inliers (the hypothesis the hierarchical
inlier search keeps) and how many of those are true, and Open3D's fitness of the voxelized clouds under the
estimate and under ground truth, at 1.5 and 3 voxels. A failure with few true matches and a wrong consensus
is a descriptor failure; one whose wrong pose overlaps the clouds as much as ground truth (a symmetric room
turned by 90 or 180 deg) cannot be told from the right one by any check on the overlap.

    .venv/bin/python benchmarks/failure_modes.py --tuning --seed 6001 --pairs 12 --dataset 3dlomatch
"""

from __future__ import annotations

import argparse

import numpy as np
import open3d as o3d
import torch

from bufferx_o3d.config import BufferXConfig
from bufferx_o3d.datasets.registry import get_suite
from bufferx_o3d.io import as_points
from bufferx_o3d.metrics import score_registration
from bufferx_o3d.pipeline import BufferX
from bufferx_o3d.sampling import voxel_down
from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args
from bufferx_o3d.transforms import transform_points


def fitness(source: np.ndarray, target: np.ndarray, T: np.ndarray, distance: float) -> float:
    """Open3D's fitness: the share of source points with a target point within ``distance`` under ``T``."""
    pcd = [o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)) for p in (source, target)]
    return o3d.pipelines.registration.evaluate_registration(pcd[0], pcd[1], distance, T).fitness


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default="3dlomatch", help="benchmark dataset (simulated)")
    ap.add_argument("--pairs", type=int, default=12)
    ap.add_argument("--preset", default="accurate", help="registration preset")
    ap.add_argument("--weights", default=None, help="checkpoint name or path (default: the bundled one)")
    add_benchmark_seed_arguments(ap)
    args = ap.parse_args()
    seed = seed_from_args(args)
    torch.set_num_threads(1)
    kwargs = {} if args.weights is None else {"weights": args.weights}
    bx = BufferX(BufferXConfig.preset(args.preset), **kwargs)
    (dataset,) = get_suite("sim", [args.dataset], None, args.pairs, seed)
    failures = []
    for i in range(len(dataset)):
        pair = dataset.load(i)
        result = bx.register(pair.source, pair.target)
        score = score_registration(result.transformation, pair.T_gt, pair.criteria, pair.info)
        search = result.inlier_search
        if search is None:
            print(f"{pair.pair_id}: FAIL before the inlier search: {result.message}", flush=True)
            failures.append((0, False))
            continue
        true = np.linalg.norm(transform_points(pair.T_gt, search.source) - search.target, axis=1) < search.distance
        src_v, tgt_v = (voxel_down(as_points(c), result.voxel_size) for c in (pair.source, pair.target))
        fit = {
            name: [fitness(src_v, tgt_v, T, k * result.voxel_size) for k in (1.5, 3.0)]
            for name, T in (("estimate", result.transformation), ("ground truth", pair.T_gt))
        }
        row = (
            f"{pair.pair_id}: {'ok' if score.success else 'FAIL'} RTE {score.rte:.2f} m RRE {score.rre:.1f} deg, "
            f"{search.num_matches} matches, {int(true.sum())} true, consensus {search.num_inliers} "
            f"({int((true & search.mask).sum())} true), fitness at 1.5 / 3 voxels: estimate "
            f"{fit['estimate'][0]:.3f} / {fit['estimate'][1]:.3f}, ground truth "
            f"{fit['ground truth'][0]:.3f} / {fit['ground truth'][1]:.3f}"
        )
        print(row, flush=True)
        if not score.success:
            failures.append((int(true.sum()), fit["estimate"][0] >= fit["ground truth"][0]))
    n = len(dataset)
    print(f"\n{n - len(failures)} / {n} registered ({args.dataset}-like, seed {seed}, preset {args.preset}).")
    if failures:
        wrong_fits = sum(f[1] for f in failures)
        print(
            f"Failures: {len(failures)}; true matches in them {min(f[0] for f in failures)}-"
            f"{max(f[0] for f in failures)}; the wrong pose fits the clouds at least as well as ground truth "
            f"(1.5 voxels) in {wrong_fits} of {len(failures)}."
        )


if __name__ == "__main__":
    main()
