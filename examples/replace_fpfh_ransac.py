"""Open3D's global-registration tutorial flow, with BUFFER-X in place of FPFH + RANSAC.

The tutorial picks a voxel size by hand, computes FPFH features and runs RANSAC, then refines with
point-to-plane ICP. The only change for BUFFER-X is the global step: one call, no voxel size, no
feature radius (search for "BUFFER-X" below). ``--method fpfh`` runs the tutorial unchanged, and
``--compare`` runs both on the same pair.

    python examples/replace_fpfh_ransac.py                      # a simulated 3DMatch-like pair
    python examples/replace_fpfh_ransac.py --source a.ply --target b.ply [--gt gt.txt]
    python examples/replace_fpfh_ransac.py --compare --quick
"""

from __future__ import annotations

import argparse
import time
from typing import Optional

import numpy as np
import open3d as o3d

import bufferx_o3d
from bufferx_o3d.io import read_point_cloud, to_open3d
from bufferx_o3d.metrics import registration_error
from bufferx_o3d.weights import WeightsError


def preprocess_point_cloud(pcd: o3d.geometry.PointCloud, voxel_size: float):
    """The tutorial's features: voxel grid, normals (2 v), FPFH (5 v)."""
    pcd_down = pcd.voxel_down_sample(voxel_size)
    pcd_down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel_size * 2, max_nn=30))
    pcd_fpfh = o3d.pipelines.registration.compute_fpfh_feature(
        pcd_down, o3d.geometry.KDTreeSearchParamHybrid(radius=voxel_size * 5, max_nn=100)
    )
    return pcd_down, pcd_fpfh


def execute_global_registration(source_down, target_down, source_fpfh, target_fpfh, voxel_size: float):
    """The tutorial's RANSAC on FPFH correspondences."""
    distance_threshold = voxel_size * 1.5
    return o3d.pipelines.registration.registration_ransac_based_on_feature_matching(
        source_down,
        target_down,
        source_fpfh,
        target_fpfh,
        True,
        distance_threshold,
        o3d.pipelines.registration.TransformationEstimationPointToPoint(False),
        3,
        [
            o3d.pipelines.registration.CorrespondenceCheckerBasedOnEdgeLength(0.9),
            o3d.pipelines.registration.CorrespondenceCheckerBasedOnDistance(distance_threshold),
        ],
        o3d.pipelines.registration.RANSACConvergenceCriteria(100000, 0.999),
    )


def refine_registration(source, target, result_global, voxel_size: float):
    """The tutorial's point-to-plane ICP from the global pose."""
    for pcd in (source, target):
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel_size * 2, max_nn=30))
    distance_threshold = voxel_size * 0.4
    return o3d.pipelines.registration.registration_icp(
        source,
        target,
        distance_threshold,
        result_global.transformation,
        o3d.pipelines.registration.TransformationEstimationPointToPlane(),
    )


def register(source, target, method: str, voxel_size: float, config: bufferx_o3d.BufferXConfig, weights: Optional[str]):
    """Global registration then ICP; returns both results."""
    if method == "fpfh":
        source_down, source_fpfh = preprocess_point_cloud(source, voxel_size)
        target_down, target_fpfh = preprocess_point_cloud(target, voxel_size)
        result_global = execute_global_registration(source_down, target_down, source_fpfh, target_fpfh, voxel_size)
    else:
        # BUFFER-X: replaces preprocess_point_cloud + execute_global_registration; no voxel size needed.
        result_global = bufferx_o3d.registration_bufferx(source, target, config=config, weights=weights)
    result_icp = refine_registration(source, target, result_global, voxel_size)
    return result_global, result_icp


def load_pair(args) -> tuple[o3d.geometry.PointCloud, o3d.geometry.PointCloud, Optional[np.ndarray]]:
    if args.source or args.target:
        if not (args.source and args.target):
            raise SystemExit("give both --source and --target")
        T_gt = np.loadtxt(args.gt).reshape(4, 4) if args.gt else None
        return to_open3d(read_point_cloud(args.source)), to_open3d(read_point_cloud(args.target)), T_gt
    from bufferx_o3d.sim import generate_pairs

    pair = generate_pairs("3dmatch-like", 1, args.seed)[0]
    source, target = to_open3d(pair.source), to_open3d(pair.target)
    if args.quick:  # thinner clouds: the same flow, a few seconds faster
        source, target = source.voxel_down_sample(0.02), target.voxel_down_sample(0.02)
    print(
        f"simulated 3dmatch-like pair (seed {args.seed}): overlap {pair.overlap:.2f}, "
        f"{len(source.points)} / {len(target.points)} points"
    )
    return source, target, pair.T_gt


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source")
    parser.add_argument("--target")
    parser.add_argument("--gt", help="4x4 ground truth T (source -> target), for RTE / RRE")
    parser.add_argument("--method", choices=["bufferx", "fpfh"], default="bufferx")
    parser.add_argument("--compare", action="store_true", help="run FPFH + RANSAC and BUFFER-X")
    parser.add_argument("--weights", help="BUFFER-X checkpoint (default: the bundled weights)")
    parser.add_argument("--voxel-size", type=float, default=0.05, help="the tutorial's hand-picked voxel (FPFH, ICP)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="thinner clouds and BUFFER-X's 'fast' preset")
    args = parser.parse_args(argv)

    source, target, T_gt = load_pair(args)
    config = bufferx_o3d.BufferXConfig.preset("fast" if args.quick else "accurate")
    for method in ["fpfh", "bufferx"] if args.compare else [args.method]:
        start = time.perf_counter()
        try:
            result_global, result_icp = register(source, target, method, args.voxel_size, config, args.weights)
        except WeightsError as exc:
            raise SystemExit(f"{exc}\nRun with --method fpfh, or pass --weights CHECKPOINT.") from None
        line = (
            f"{method:8s} global fitness {result_global.fitness:.3f} -> ICP fitness {result_icp.fitness:.3f}, "
            f"inlier RMSE {result_icp.inlier_rmse:.4f} m, {time.perf_counter() - start:.1f} s"
        )
        if T_gt is not None:
            g = registration_error(np.asarray(result_global.transformation), T_gt)
            f = registration_error(np.asarray(result_icp.transformation), T_gt)
            line += f"; RTE/RRE global {g.rte:.3f} m / {g.rre:.2f} deg, after ICP {f.rte:.3f} m / {f.rre:.2f} deg"
        print(line)
    print("transformation (source -> target):")
    print(np.array2string(np.asarray(result_icp.transformation), precision=4, suppress_small=True))


if __name__ == "__main__":
    main()
