"""Loop-closure candidates by place recognition on a recorded walk, judged against its ground truth.

For every ``--every``-th scan, the ``--top`` earlier scans (at least ``--gap`` frames back) whose BUFFER-X place
descriptor is nearest its own, anywhere along the path: what place recognition would propose where the odometry's
position is not to be trusted. Each candidate is registered and checked as ``bufferx slam`` checks a closure
(:func:`~bufferx_o3d.pipelines.loop_closure.verify_loop_closure` with the closures' registration, no drift bound),
and an accepted closure is right when it is within 0.5 m / 2 deg of the ground truth's relative pose. Prints one
row per candidate and the counts: accepted right, accepted wrong, rejected. A recording folder is what
``benchmarks/slam_vs_kiss.py`` prepares (``scans/`` and ``gt_kitti.txt``).

    .venv/bin/python benchmarks/place_candidates.py REC [--sectors 0] [--every 3] [--top 1]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bufferx_o3d.pipelines.global_registration import make_global_registration
from bufferx_o3d.pipelines.loop_closure import LoopClosureConfig, verify_loop_closure
from bufferx_o3d.pipelines.place_recognition import BufferXPlaceConfig, BufferXPlaceDescriptor
from bufferx_o3d.pipelines.scale import compute_registration_scale
from bufferx_o3d.pipelines.sequence import read_poses, read_scan_folder
from bufferx_o3d.transforms import relative_pose, rotation_error, translation_error


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording", type=Path, help="a folder with scans/ and gt_kitti.txt")
    ap.add_argument("--sectors", type=int, default=0, help="BufferXPlaceConfig.sectors (0: order-free pooling)")
    ap.add_argument("--every", type=int, default=3, help="query every this-many-th scan")
    ap.add_argument("--top", type=int, default=1, help="candidates per query, nearest descriptor first")
    ap.add_argument("--gap", type=int, default=15, help="candidates at least this many frames back")
    ap.add_argument("--preset", default="fast", help="the closures' BUFFER-X preset (bufferx slam's default)")
    args = ap.parse_args()
    truth = read_poses(args.recording / "gt_kitti.txt")
    scans = [s.astype(np.float32) for s in read_scan_folder(args.recording / "scans")]
    if len(truth) != len(scans):
        raise SystemExit(f"{len(scans)} scans but {len(truth)} ground-truth poses in {args.recording}")
    t0 = time.perf_counter()
    describer = BufferXPlaceDescriptor(BufferXPlaceConfig(sectors=args.sectors)).for_reference(scans[0])
    table = describer.session_normalize(np.stack([describer.describe(s) for s in scans]))
    per_scan = (time.perf_counter() - t0) / len(scans)
    register = make_global_registration("bufferx", args.preset, repetition_check=False, measure_fit=False)
    scale = compute_registration_scale(scans[1], scans[0])
    config = LoopClosureConfig()
    counts = {"accepted right": 0, "accepted wrong": 0, "rejected": 0}
    t0 = time.perf_counter()
    print("| query | candidate | true distance [m] | true turn [deg] | verdict | error [m / deg] |")
    print("|---:|---:|---:|---:|---|---|")
    for j in range(args.gap + 5, len(scans), args.every):
        earlier = np.arange(0, j - args.gap + 1)
        d = describer.distances(table[j : j + 1], table[earlier])[0]
        for i in earlier[np.argsort(d, kind="stable")[: args.top]]:
            c = verify_loop_closure(int(i), j, scans[i], scans[j], scale, register, config)
            true = relative_pose(truth[j], truth[i])
            te, re = translation_error(c.T_i_j, true), rotation_error(c.T_i_j, true)
            key = ("accepted right" if te < 0.5 and re < 2 else "accepted wrong") if c.accepted else "rejected"
            counts[key] += 1
            apart = float(np.linalg.norm(truth[j][:3, 3] - truth[i][:3, 3]))
            verdict = "accepted" if c.accepted else c.reason.split(":")[0]
            error = f"{te:.2f} / {re:.1f}" if c.accepted else ""
            print(f"| {j} | {i} | {apart:.1f} | {rotation_error(truth[j], truth[i]):.0f} | {verdict} | {error} |")
    n = sum(counts.values())
    print(
        f"\n{n} candidates verified in {time.perf_counter() - t0:.1f} s ({per_scan * 1000:.0f} ms a scan for the "
        f"descriptors): " + ", ".join(f"{k} {v}" for k, v in counts.items())
    )


if __name__ == "__main__":
    main()
