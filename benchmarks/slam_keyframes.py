"""Loop-closing SLAM with fewer scans kept: what ``SLAMConfig.keyframe_every`` (``bufferx slam --keyframe-every``)
costs in closures and trajectory error, and what it saves in memory.

One simulated lap (kitti-like, a VLP-16; the drive goes on 21 scans past its start), its ground truth turned into
odometry that drifts ``--drift`` of the path (:func:`~bufferx_o3d.pipelines.simulation.drifted_odometry`), fed
scan by scan to :class:`~bufferx_o3d.pipelines.slam.LoopClosingSLAM` (BUFFER-X 'fast' closures) once per
``keyframe_every``. Printed per run: the scans kept and their memory, the closures verified and accepted, how
many accepted closures are right (within 0.5 m / 2 deg of ground truth), the ATE of the odometry and of the graph,
and the wall time.

    python benchmarks/slam_keyframes.py                    # test seed 9000
    python benchmarks/slam_keyframes.py --tuning --seed 0  # the lap of tests/test_loop_closure_drift.py
"""

from __future__ import annotations

import argparse
import time

import numpy as np


class ReplayedOdometry:
    """``register(scan) -> T_world_sensor``: the given poses, one per call, in order."""

    def __init__(self, poses: list[np.ndarray]):
        self.poses = list(poses)
        self.calls = 0

    def register(self, scan) -> np.ndarray:
        pose = self.poses[self.calls]
        self.calls += 1
        return pose


def main(argv=None) -> None:
    from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_benchmark_seed_arguments(parser)
    parser.add_argument("--preset", default="kitti-like")
    parser.add_argument("--sensor", default="vlp16")
    parser.add_argument("--method", choices=["bufferx", "fpfh"], default="bufferx")
    parser.add_argument("--drift", type=float, default=0.05, help="odometry drift, a share of the path")
    parser.add_argument("--keyframes", default="1,2,5,10", help="the keyframe_every values to run")
    parser.add_argument("--query-every", type=int, default=1, help="SLAMConfig.query_every")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    seed = seed_from_args(args)

    import torch

    from bufferx_o3d.hardware import apply_threads, choose_precision, cpu_capability
    from bufferx_o3d.metrics import absolute_trajectory_error, closure_is_right
    from bufferx_o3d.pipelines.global_registration import global_registration_for_example
    from bufferx_o3d.pipelines.simulation import drifted_odometry, lap_frames, simulate_drives
    from bufferx_o3d.pipelines.slam import LoopClosingSLAM, SLAMConfig
    from bufferx_o3d.transforms import relative_pose

    threads = apply_threads(args.threads)
    lap = lap_frames(args.preset, seed)
    drive = simulate_drives(args.preset, [(args.sensor, 0, 0, lap + 21)], seed)[0]
    odometry = drifted_odometry(drive.poses, args.drift)
    register = global_registration_for_example(args.method, True, None)
    points = np.mean([len(s) for s in drive.scans])
    cap = cpu_capability()
    precision = choose_precision("auto", torch.device("cpu"), cap, False)
    print(
        f"{args.preset} seed {seed}, {args.sensor}: {len(drive.scans)} scans ({points:.0f} points a scan), one lap "
        f"{lap} scans; odometry drift {100 * args.drift:g} % (ATE {absolute_trajectory_error(odometry, drive.poses):.3f}"
        f" m); {args.method} 'fast' closures, query_every {args.query_every}; {cap.model} ({cap.label}), {threads} "
        f"thread(s), {precision}"
    )
    print(
        "\n| keyframe_every | scans kept | their memory | closures verified | accepted | right | ATE odometry "
        "| ATE with closures | wall |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for every in (int(k) for k in args.keyframes.split(",")):
        t0 = time.perf_counter()
        cfg = SLAMConfig(keyframe_every=every, query_every=args.query_every)
        slam = LoopClosingSLAM(register, cfg, odometry=ReplayedOdometry(odometry))
        for scan in drive.scans:
            slam.add_scan(scan)
        wall = time.perf_counter() - t0
        accepted = [c for c in slam.closures if c.accepted]
        right = 0
        for c in accepted:
            right += closure_is_right(c.T_i_j, relative_pose(drive.poses[c.j], drive.poses[c.i]))
        memory = sum(s.nbytes for s in slam.keyframes.values()) / 2**20
        after = absolute_trajectory_error(slam.poses, drive.poses)
        print(
            f"| {every} | {len(slam.keyframes)} | {memory:.1f} MB | {len(slam.closures)} | {len(accepted)} | {right} | "
            f"{absolute_trajectory_error(odometry, drive.poses):.3f} m | {after:.3f} m | {wall:.0f} s |",
            flush=True,
        )


if __name__ == "__main__":
    main()
