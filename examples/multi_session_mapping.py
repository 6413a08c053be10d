"""Multi-session mapping: two recordings of the same place, aligned with no initial guess.

Each session gets its own KISS-ICP odometry (its frame: its first scan). BUFFER-X registers keyframes
of session B against keyframes of session A, across sensors, with no initial guess; verified closures
that agree on one alignment seed a merged GTSAM pose graph, where all verified closures are robust
factors. Prints the inter-session alignment error against ground truth and writes the merged map.

    python examples/multi_session_mapping.py      # two simulated drives: VLP-16, OS0-128 a lap later
    python examples/multi_session_mapping.py --folder-a day1/ --folder-b day2/
    python examples/multi_session_mapping.py --method fpfh --quick
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Optional

import numpy as np

from bufferx_o3d.pipelines import (
    MultiSessionConfig,
    Session,
    absolute_trajectory_error,
    align_sessions,
    compute_odometry,
    global_registration_for_example,
    registration_error,
)
from bufferx_o3d.pipelines.mapping import write_map
from bufferx_o3d.pipelines.sequence import read_poses, read_scan_folder
from bufferx_o3d.pipelines.simulation import simulate_drives
from bufferx_o3d.transforms import inverse
from bufferx_o3d.weights import WeightsError


def load_sessions(args) -> tuple[list[list[np.ndarray]], Optional[list[list[np.ndarray]]]]:
    """Scans of both sessions and, when known, their ground-truth poses in one world frame."""
    if args.folder_a or args.folder_b:
        if not (args.folder_a and args.folder_b):
            raise SystemExit("give both --folder-a and --folder-b")
        scans = [read_scan_folder(f, limit=args.frames) for f in (args.folder_a, args.folder_b)]
        gts = [args.gt_a, args.gt_b]
        gt = [read_poses(g)[: len(s)] for g, s in zip(gts, scans)] if all(gts) else None
        return scans, gt
    # Session B drives the same loop a lap later, starting a third of a session further on.
    spec = [(args.sensor_a, 0, 0, args.frames), (args.sensor_b, 1, args.frames // 3, args.frames)]
    drives = simulate_drives(args.preset, spec, args.seed)
    for d in drives:
        print(f"session with {d.sensor}: {len(d.scans)} scans, {np.mean([len(x) for x in d.scans]):.0f} points each")
    return [d.scans for d in drives], [d.poses for d in drives]


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--folder-a")
    parser.add_argument("--folder-b")
    parser.add_argument("--gt-a", help="ground-truth poses of session A (KITTI format, shared world frame)")
    parser.add_argument("--gt-b")
    parser.add_argument("--preset", default="kitti-like", help="simulator preset (a vehicle preset with loops)")
    parser.add_argument("--sensor-a", default="vlp16", help="simulated sensor of session A")
    parser.add_argument("--sensor-b", default="os0_128", help="simulated sensor of session B")
    parser.add_argument("--frames", type=int, default=None, help="scans per session (default: 30, quick: 9)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", choices=["bufferx", "fpfh"], default="bufferx", help="global registration")
    parser.add_argument("--weights", help="BUFFER-X checkpoint (default: the bundled weights)")
    parser.add_argument("--keyframes", type=int, default=None, help="keyframes per session (default: 5, quick: 2)")
    parser.add_argument("--out", default="out/multi_session", help="output folder")
    parser.add_argument("--quick", action="store_true", help="fewer scans and keyframes, BUFFER-X 'fast' preset")
    args = parser.parse_args(argv)
    args.frames = args.frames or (9 if args.quick else 30)
    keyframes = args.keyframes or (2 if args.quick else 5)

    scans, gt = load_sessions(args)
    try:
        register = global_registration_for_example(args.method, args.quick, args.weights)
    except WeightsError as exc:
        raise SystemExit(str(exc)) from None
    start = time.perf_counter()
    a, b = (Session(s, compute_odometry(s)) for s in scans)
    result = align_sessions(a, b, register, MultiSessionConfig(keyframes_per_session=keyframes))
    seconds = time.perf_counter() - start
    for c in result.closures:
        mark = "*" if any(c is k for k in result.consensus) else " "
        print(f" {mark} A{c.i:3d} <- B{c.j:3d}: {c.reason} (fitness {c.fitness:.2f})")
    print(
        f"{sum(c.accepted for c in result.closures)} of {len(result.closures)} inter-session closures accepted, "
        f"{len(result.consensus)} in the consensus (*), {seconds:.1f} s"
    )
    if gt is not None:
        gt_a, gt_b = gt
        T_gt = inverse(gt_a[0]) @ gt_b[0]
        err = registration_error(result.T_a_b, T_gt)
        in_a = [inverse(gt_a[0]) @ T for T in gt_a + gt_b]
        ate = absolute_trajectory_error(result.poses_a + result.poses_b, in_a, align=False)
        print(
            f"inter-session alignment error: {err.rte:.3f} m / {err.rre:.2f} deg; "
            f"merged-trajectory ATE (A's frame, no re-alignment) {ate:.3f} m"
        )
    out = Path(args.out)
    path = write_map(out / "map.ply", a.scans + b.scans, result.poses_a + result.poses_b, result.scale.voxel_size)
    print(f"wrote {path} and {result.graph.write(out / 'pose_graph.json')}")


if __name__ == "__main__":
    main()
