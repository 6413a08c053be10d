"""Multi-session mapping: several recordings of one place merged into one map, with no initial guess.

Each session gets its own KISS-ICP odometry (its frame: its first scan). Every keyframe of every session gets
a place descriptor pooled from BUFFER-X patch descriptors (or Scan Context); each new session's keyframes
retrieve their nearest keyframes of the map merged so far, and the most similar pairs are verified by
BUFFER-X + refinement + the rejection tests. Verified closures that agree on one alignment add the session
to the map; a session that agrees with nothing is reported and left out. One GTSAM pose graph with every
session's odometry and the closures places all sessions in the first one's frame. Prints each session's
alignment error against ground truth and the merged map's ATE, and writes the merged map.

    python examples/multi_session_mapping.py            # three simulated drives: VLP-16, OS0-128, OS1-64
    python examples/multi_session_mapping.py --folder day1/ --folder day2/ --folder day3/
    python examples/multi_session_mapping.py --candidates evenly_spaced      # the pairwise-keyframe path
    python examples/multi_session_mapping.py --engine ray --workers 2        # verification on Ray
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
    compute_odometry,
    global_registration_for_example,
    registration_error,
)
from bufferx_o3d.pipelines.mapping import write_map
from bufferx_o3d.pipelines.multi_session import map_sessions
from bufferx_o3d.pipelines.sequence import read_poses, read_scan_folder
from bufferx_o3d.pipelines.simulation import simulate_drives
from bufferx_o3d.pipelines.verification import RegistrationFactory, make_engine
from bufferx_o3d.transforms import inverse
from bufferx_o3d.weights import WeightsError

SENSORS = ("vlp16", "os0_128", "os1_64")


def load_sessions(args) -> tuple[list[list[np.ndarray]], Optional[list[list[np.ndarray]]]]:
    """Scans of every session and, when known, their ground-truth poses in one world frame."""
    if args.folder:
        if len(args.folder) < 2:
            raise SystemExit("give at least two --folder (one per session)")
        if args.gt and len(args.gt) != len(args.folder):
            raise SystemExit("give one --gt per --folder, or none")
        # A corrupt scan file is skipped with a warning naming it.
        scans = [read_scan_folder(f, limit=args.frames, skip_unreadable=True) for f in args.folder]
        gt = [read_poses(g)[: len(s)] for g, s in zip(args.gt, scans)] if args.gt else None
        return scans, gt
    # Each session drives the loop a lap after the previous one and starts 60% of a session further on (a
    # third in quick mode, whose sessions are short).
    step = args.frames // 3 if args.quick else int(0.6 * args.frames)
    spec = [(SENSORS[k % 3], k, k * step, args.frames) for k in range(args.sessions)]
    drives = simulate_drives(args.preset, spec, args.seed)
    for d in drives:
        print(f"session with {d.sensor}: {len(d.scans)} scans, {np.mean([len(x) for x in d.scans]):.0f} points each")
    return [d.scans for d in drives], [d.poses for d in drives]


def main(argv: Optional[list[str]] = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--folder", action="append", help="a session's scan folder (repeat, one per session)")
    parser.add_argument("--gt", action="append", help="a session's ground-truth poses (KITTI format, shared frame)")
    parser.add_argument("--preset", default="kitti-like", help="simulator preset (a vehicle preset with loops)")
    parser.add_argument("--sessions", type=int, default=3, help="simulated sessions")
    parser.add_argument("--frames", type=int, default=None, help="scans per session (default: 60, quick: 12)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--method", choices=["bufferx", "fpfh"], default="bufferx", help="global registration")
    parser.add_argument("--weights", help="BUFFER-X checkpoint (default: the bundled weights)")
    parser.add_argument("--candidates", choices=["retrieval", "evenly_spaced"], default="retrieval")
    parser.add_argument(
        "--descriptor", choices=["bufferx", "scan_context"], default=None, help="place descriptor (default: bufferx)"
    )
    parser.add_argument("--budget", type=int, default=None, help="registrations per session (default: 16, quick: 5)")
    parser.add_argument("--keyframes", type=int, default=None, help="evenly_spaced: keyframes per session (5, quick 2)")
    parser.add_argument("--engine", choices=["in-process", "ray"], default="in-process", help="verification engine")
    parser.add_argument("--workers", type=int, default=2, help="Ray workers (local Ray)")
    parser.add_argument("--ray-address", default=None, help="join a running Ray cluster instead of a local one")
    parser.add_argument("--out", default="out/multi_session", help="output folder (map, graph, descriptor cache)")
    parser.add_argument("--quick", action="store_true", help="fewer scans, BUFFER-X 'fast' preset")
    args = parser.parse_args(argv)
    args.frames = args.frames or (12 if args.quick else 60)
    # BUFFER-X place descriptors need the BUFFER-X network; with FPFH + RANSAC, Scan Context needs nothing.
    args.descriptor = args.descriptor or ("bufferx" if args.method == "bufferx" else "scan_context")

    scans, gt = load_sessions(args)
    try:
        register = global_registration_for_example(args.method, args.quick, args.weights)
    except WeightsError as exc:
        raise SystemExit(str(exc)) from None
    factory = RegistrationFactory(args.method, "fast" if args.quick else "accurate", args.weights)
    engine = make_engine(args.engine, register, factory, args.workers, args.ray_address)
    cfg = MultiSessionConfig(
        candidates=args.candidates,
        place_descriptor=args.descriptor,
        max_verifications=args.budget or (5 if args.quick else 16),
        keyframes_per_session=args.keyframes or (2 if args.quick else 5),
    )
    start = time.perf_counter()
    sessions = [Session(s, compute_odometry(s)) for s in scans]
    out = Path(args.out)
    try:
        result = map_sessions(sessions, register, cfg, engine=engine, cache=out / "descriptors")
    finally:
        engine.close()
    seconds = time.perf_counter() - start
    for s in range(1, len(sessions)):
        for c in result.closures[s]:
            mark = "*" if any(c is k for k in result.consensus[s]) else " "
            m, k = result.keyframes[c.i]
            print(f" {mark} S{m}:{k:<4d} <- S{s}:{c.j:<4d} {c.reason} (fitness {c.fitness:.2f})")
        status = "aligned" if result.T_map_session[s] is not None else f"NOT aligned: {result.unaligned[s]}"
        print(f"session {s}: {len(result.consensus[s])} closures in the consensus (*), {status}")
    for s, found in enumerate(result.revisits):
        if found:
            print(f"session {s}: {sum(c.accepted for c in found)} of {len(found)} revisits (closures within it) kept")
    timing = ", ".join(f"{k} {v:.1f} s" for k, v in result.timings.items())
    print(f"{result.num_verifications} registrations, {seconds:.1f} s ({timing}, engine {args.engine})")
    aligned = result.aligned()
    if gt is not None:
        in_map = [[inverse(gt[0][0]) @ T for T in g] for g in gt]
        for s in aligned[1:]:
            err = registration_error(result.T_map_session[s], in_map[s][0])
            print(f"session {s}: alignment error {err.rte:.3f} m / {err.rre:.2f} deg")
        est = [T for s in aligned for T in result.poses[s]]
        ate = absolute_trajectory_error(est, [T for s in aligned for T in in_map[s]], align=False)
        print(
            f"{len(aligned)} of {len(sessions)} sessions in the map; merged-map ATE (first session's frame) {ate:.3f} m"
        )
        ate = absolute_trajectory_error(est, [T for s in aligned for T in in_map[s]], align=True)
        print(f"merged-map ATE after one rigid alignment to ground truth {ate:.3f} m")
    map_scans = [x for s in aligned for x in sessions[s].scans]
    map_poses = [T for s in aligned for T in result.poses[s]]
    scale = next(iter(result.scales.values())) if result.scales else None
    voxel = scale.voxel_size if scale is not None else 0.2
    path = write_map(out / "map.ply", map_scans, map_poses, voxel)
    print(f"wrote {path} and {result.graph.write(out / 'pose_graph.json')}")


if __name__ == "__main__":
    main()
