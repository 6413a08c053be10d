"""Pose-graph SLAM on a drive that revisits places: KISS-ICP odometry + BUFFER-X loop closures + GTSAM.

Scans are fed one by one: KISS-ICP gives odometry, every scan looks for earlier scans near its
estimated position that are far back along the path, candidates are verified by global registration
(no initial guess, so drift does not matter) and refinement, the largest set of verified closures that are
consistent with each other through odometry (or one confident closure alone) becomes robust factors, and the
graph is re-optimized. Prints the trajectory error (ATE) before and after loop closure. With
``--inject-wrong-closure`` a deliberately wrong closure is added at the end to show that the robust
back end ignores it.

    python examples/slam_loop_closure.py                         # a simulated revisiting drive
    python examples/slam_loop_closure.py --folder seq/ --gt poses.txt
    python examples/slam_loop_closure.py --method fpfh --quick --inject-wrong-closure
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Optional

import numpy as np

from bufferx_o3d.metrics import closure_is_right, registration_error
from bufferx_o3d.pipelines import (
    LoopClosingSLAM,
    PoseGraphConfig,
    SLAMConfig,
    absolute_trajectory_error,
    global_registration_for_example,
)
from bufferx_o3d.pipelines.loop_closure import closure_summary
from bufferx_o3d.pipelines.odometry import OdometryConfig
from bufferx_o3d.pipelines.sequence import read_poses, read_scan_folder, write_poses
from bufferx_o3d.pipelines.simulation import lap_frames, simulate_drives
from bufferx_o3d.transforms import relative_pose
from bufferx_o3d.weights import WeightsError

REVISIT = 8  # scans past one lap: the drive is back at its start and sees it again


def load_sequence(args) -> tuple[list[np.ndarray], Optional[list[np.ndarray]]]:
    """Scans and (if known) ground-truth poses: a folder on disk or a simulated drive."""
    if args.folder:
        scans = read_scan_folder(args.folder, limit=args.frames or (180 if args.quick else 200))
        return scans, (read_poses(args.gt)[: len(scans)] if args.gt else None)
    frames = args.frames or (180 if args.quick else 200)
    lap = lap_frames(args.preset, args.seed, frames)
    if args.frames is None and lap >= frames:  # the default is too short for this scene's lap
        frames = lap + REVISIT
        print(f"one lap of this drive is {lap} scans: simulating {frames} so that it returns to its start")
    drive = simulate_drives(args.preset, [(args.sensor, 0, 0, frames)], args.seed)[0]
    print(
        f"simulated {args.preset} drive with a {args.sensor} (seed {args.seed}): {len(drive.scans)} scans, "
        f"one lap is {drive.lap} scans"
    )
    if drive.lap >= len(drive.scans):
        print(f"the drive ends before it returns to its start: pass --frames {drive.lap + REVISIT} for a loop closure")
    return drive.scans, drive.poses


def off_ground_truth(closure, gt: list[np.ndarray]) -> str:
    """How far a closure's pose is from the ground-truth relative pose of its two scans."""
    err = registration_error(closure.T_i_j, relative_pose(gt[closure.j], gt[closure.i]))
    return f"{err.rte:.2f} m / {err.rre:.1f} deg"


def wrong_closure(poses: list[np.ndarray]) -> tuple[int, int, np.ndarray]:
    """The two scans farthest apart, claimed to be 2 m and 30 degrees from each other."""
    pos = np.array([T[:3, 3] for T in poses])
    d = np.linalg.norm(pos[:, None] - pos[None], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [2.0, 0.0, 0.0]
    return int(min(i, j)), int(max(i, j)), T


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--folder", help="folder of scans in driving order (KITTI velodyne/*.bin, .ply, ...)")
    parser.add_argument("--gt", help="ground-truth poses (KITTI format) to report ATE")
    parser.add_argument("--preset", default="kitti-like", help="simulator vehicle preset when no --folder")
    parser.add_argument("--sensor", default="vlp16", help="simulated LiDAR")
    parser.add_argument(
        "--frames", type=int, default=None, help="number of scans (default: 200, quick: 180, or a lap and 8 more)"
    )
    parser.add_argument("--query-every", type=int, default=None, help="closure search period (default: 4, quick: 8)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", choices=["bufferx", "fpfh"], default="bufferx", help="global registration")
    parser.add_argument("--weights", help="BUFFER-X checkpoint (default: the bundled weights)")
    parser.add_argument("--optimizer", choices=["lm", "gnc", "isam2"], default="lm")
    parser.add_argument("--inject-wrong-closure", action="store_true")
    parser.add_argument(
        "--no-safety-net",
        action="store_true",
        help="plain KISS-ICP odometry: no step check, no BUFFER-X re-registration of a failed step",
    )
    parser.add_argument("--out", default="out/slam", help="output folder")
    parser.add_argument("--quick", action="store_true", help="fewer scans and BUFFER-X's 'fast' preset")
    args = parser.parse_args(argv)
    query_every = args.query_every or (8 if args.quick else 4)

    scans, gt = load_sequence(args)
    try:
        register = global_registration_for_example(args.method, args.quick, args.weights)
    except WeightsError as exc:
        raise SystemExit(str(exc)) from None
    config = SLAMConfig(
        pose_graph=PoseGraphConfig(optimizer=args.optimizer),
        query_every=query_every,
        odometry=OdometryConfig(safety_net=not args.no_safety_net),
    )
    slam = LoopClosingSLAM(register, config)
    start = time.perf_counter()
    for k, scan in enumerate(scans):
        for c in slam.add_scan(scan):
            truth = "" if gt is None else f", {off_ground_truth(c, gt)} from ground truth"
            print(f"scan {k:3d}: closure with scan {c.i:3d}: {c.reason} (fitness {c.fitness:.2f}{truth})")
    seconds = time.perf_counter() - start
    print(f"{closure_summary(slam.closures, len(scans))}, {seconds:.1f} s ({seconds / len(scans):.2f} s per scan)")
    if gt is not None and slam.closures:
        kept = [c for c in slam.closures if c.accepted]
        right = sum(closure_is_right(c.T_i_j, relative_pose(gt[c.j], gt[c.i])) for c in kept)
        print(
            f"closures in the graph at the end: {len(kept)}, {right} right and {len(kept) - right} wrong (ground truth)"
        )
    if gt is not None:
        print(
            f"ATE: odometry only {absolute_trajectory_error(slam.odometry_poses, gt):.3f} m, "
            f"with loop closures {absolute_trajectory_error(slam.poses, gt):.3f} m"
        )
    if args.inject_wrong_closure:
        i, j, T = wrong_closure(slam.poses)
        edge = slam.graph.add_edge(i, j, T, kind="loop")
        slam.graph.optimize()
        line = f"wrong closure {i} <- {j} injected: graph weight {slam.graph.edge_weight(edge):.3f}"
        if gt is not None:
            line += f", ATE {absolute_trajectory_error(slam.poses, gt):.3f} m"
        print(line)
    out = Path(args.out)
    print(f"wrote {write_poses(out / 'poses.txt', slam.poses)}, {slam.graph.write(out / 'pose_graph.json')}")


if __name__ == "__main__":
    main()
