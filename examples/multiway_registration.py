"""Multiway registration: a sequence of scans -> robust GTSAM pose graph -> one merged map.

Consecutive scans are registered globally (BUFFER-X: no initial guess) and refined; non-adjacent scans
near each other become loop-closure candidates, verified the same way; a pose graph with robust loop
factors is optimized; the scans are merged into a voxel-downsampled PLY map. The graph is also written
as an Open3D ``PoseGraph`` (``o3d.io.read_pose_graph``) for Open3D's own tools.

    python examples/multiway_registration.py                   # a simulated sequence
    python examples/multiway_registration.py --folder scans/ [--gt poses.txt] [--out out/]
    python examples/multiway_registration.py --method fpfh --quick
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Optional

import numpy as np

from bufferx_o3d.pipelines import (
    MultiwayConfig,
    absolute_trajectory_error,
    global_registration_for_example,
    multiway_registration,
)
from bufferx_o3d.pipelines.mapping import write_map
from bufferx_o3d.pipelines.sequence import read_poses, read_scan_folder, write_poses
from bufferx_o3d.sampling import voxel_down
from bufferx_o3d.weights import WeightsError


def load_sequence(args) -> tuple[list[np.ndarray], Optional[list[np.ndarray]]]:
    """Scans and (if known) ground-truth poses: a folder on disk or a simulated sequence."""
    if args.folder:
        scans = read_scan_folder(args.folder, limit=args.frames)
        gt = read_poses(args.gt)[: len(scans)] if args.gt else None
        print(f"{len(scans)} scans from {args.folder}")
        return scans, gt
    from bufferx_o3d.sim import generate_sequence

    seq = generate_sequence(args.preset, args.frames, args.seed)
    scans = [voxel_down(s, 0.25) for s in seq.scans] if args.quick else seq.scans
    print(
        f"simulated {args.preset} sequence (seed {args.seed}): {len(scans)} scans, "
        f"{np.mean([len(s) for s in scans]):.0f} points each"
    )
    return scans, seq.poses


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--folder", help="folder of scans (KITTI velodyne/*.bin, .ply, .pcd, .npy, ...)")
    parser.add_argument("--gt", help="ground-truth poses (KITTI format) to report ATE")
    parser.add_argument("--preset", default="kitti-like", help="simulator preset when no --folder")
    parser.add_argument("--frames", type=int, default=None, help="number of scans (default: 12, quick: 6)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", choices=["bufferx", "fpfh"], default="bufferx", help="global registration")
    parser.add_argument("--weights", help="BUFFER-X checkpoint (default: the bundled weights)")
    parser.add_argument("--out", default="out/multiway", help="output folder")
    parser.add_argument(
        "--quick", action="store_true", help="fewer, thinner simulated scans and BUFFER-X's 'fast' preset"
    )
    args = parser.parse_args(argv)
    args.frames = args.frames or (6 if args.quick else 12)

    scans, gt = load_sequence(args)
    try:
        register = global_registration_for_example(args.method, args.quick, args.weights)
    except WeightsError as exc:
        raise SystemExit(str(exc)) from None
    start = time.perf_counter()
    result = multiway_registration(scans, register, MultiwayConfig())
    seconds = time.perf_counter() - start

    accepted = [c for c in result.closures if c.accepted]
    failed_odometry = [e for e in result.odometry if not e.accepted]
    print(
        f"{len(result.odometry)} odometry edges ({len(failed_odometry)} refined from identity), "
        f"{len(accepted)} of {len(result.closures)} loop closures accepted, {seconds:.1f} s"
    )
    for c in result.closures:
        note = f", fitness {c.fitness:.2f}, graph weight {_weight(result, c):.2f}" if c.accepted else ""
        print(f"  closure {c.i:3d} <- {c.j:3d}: {c.reason}{note}")
    if gt is not None:
        print(
            f"ATE: chained odometry {absolute_trajectory_error(result.odometry_poses, gt):.3f} m, "
            f"pose graph {absolute_trajectory_error(result.poses, gt):.3f} m"
        )

    out = Path(args.out)
    map_path = write_map(out / "map.ply", scans, result.poses, result.scale.voxel_size)
    graph_path = result.graph.write(out / "pose_graph.json")
    poses_path = write_poses(out / "poses.txt", result.poses)
    print(f"wrote {map_path}, {graph_path}, {poses_path}")


def _weight(result, closure) -> float:
    edge = next(e for e in result.graph.edges if e.kind == "loop" and (e.i, e.j) == (closure.i, closure.j))
    return result.graph.edge_weight(edge)


if __name__ == "__main__":
    main()
