"""Simulated recordings written as ROS 2 bags, for the commands of docs/slam-cli.md.

    python docs/results/slam-cli/simulate_bags.py out/bags

Writes ``drive/`` (one VLP-16 drive of 180 scans, more than a lap of a kitti-like loop, so it revisits places) and
``session_0/``, ``session_1/``, ``session_2/`` (VLP-16, OS0-128, OS1-64: 60 scans each, each a lap after the one
before and 36 scans further on, so consecutive sessions share about 24 scans' worth of street), each a ROS 2 bag
(sqlite3; ``--storage mcap`` for mcap) with ``sensor_msgs/PointCloud2`` on ``/points`` at 10 Hz, and the
simulator's ground truth beside them as TUM files (``*_gt.txt``, one world frame for all).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bufferx_o3d.pipelines.readers.rosbag import write_rosbag
from bufferx_o3d.pipelines.sequence import write_tum
from bufferx_o3d.pipelines.simulation import simulate_drives


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    drive = simulate_drives("kitti-like", [("vlp16", 0, 0, 180)], args.seed)
    sessions = simulate_drives("kitti-like", [(s, k, 36 * k, 60) for k, s in enumerate(("vlp16", "os0_128", "os1_64"))],
                               args.seed)  # fmt: skip
    for name, d, t0 in [("drive", drive[0], 0.0)] + [
        (f"session_{k}", d, 1000.0 * (k + 1)) for k, d in enumerate(sessions)
    ]:
        stamps = [t0 + 0.1 * k for k in range(len(d.scans))]
        write_rosbag(args.out / name, d.scans, stamps, storage=args.storage)
        write_tum(args.out / f"{name}_gt.txt", stamps, d.poses)
        print(f"wrote {args.out / name}: {len(d.scans)} {d.sensor} scans")


if __name__ == "__main__":
    main()
