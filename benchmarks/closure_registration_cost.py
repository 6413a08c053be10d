"""The loop closures' registration with every point of the scans and measured again on them, against the pipelines'
registration (scans subsampled to ``SCAN_MAX_POINTS``, BUFFER-X's own fit): same pairs, same process, alternating.

The pairs are the closures a ``bufferx slam`` run verified (its ``closures.txt``), read from the recording's folder
of scans; each pair is registered by both variants one after the other (the order alternating from pair to pair),
so a machine whose speed drifts slows both alike. Each result is then refined and checked as a closure is
(:func:`~bufferx_o3d.pipelines.loop_closure.verify_loop_closure`, without the odometry's drift bound). Prints, per
variant, the median and total time of the registration and of the whole verification, how many closures are
accepted, and how far the two variants' refined poses are apart.

    .venv/bin/python benchmarks/closure_registration_cost.py --scans REC/scans --run OUT [--preset fast]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bufferx_o3d.io import read_point_cloud
from bufferx_o3d.pipelines.global_registration import SCAN_MAX_POINTS, make_global_registration
from bufferx_o3d.pipelines.loop_closure import verify_loop_closure
from bufferx_o3d.pipelines.scale import compute_registration_scale
from bufferx_o3d.transforms import relative_pose, rotation_error, translation_error


def read_pairs(closures: Path) -> list[tuple[str, str]]:
    """(scan i, scan j) file names of each row of a ``closures.txt``."""
    rows = [line.split("\t") for line in closures.read_text().splitlines() if line and not line.startswith("#")]
    return [(row[2], row[3]) for row in rows]


class Timed:
    """A global registration that keeps the wall time of each call (:attr:`seconds`)."""

    def __init__(self, register) -> None:
        self.register, self.seconds = register, []

    def __call__(self, source: np.ndarray, target: np.ndarray):
        t0 = time.perf_counter()
        out = self.register(source, target)
        self.seconds.append(time.perf_counter() - t0)
        return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=Path, required=True, help="the recording's folder of scans")
    ap.add_argument("--run", type=Path, required=True, help="a bufferx slam output folder (its closures.txt)")
    ap.add_argument("--preset", default="fast", help="BUFFER-X preset of the closures (bufferx slam's default)")
    ap.add_argument("--max-pairs", type=int, default=0, help="at most this many pairs (0: all)")
    args = ap.parse_args()
    pairs = read_pairs(args.run / "closures.txt")
    if args.max_pairs:
        pairs = pairs[: args.max_pairs]
    if not pairs:
        raise SystemExit(f"{args.run / 'closures.txt'} lists no closures")
    variants = {
        "every point, fit measured": Timed(
            make_global_registration(
                "bufferx", args.preset, repetition_check=False, measure_fit=True, max_points=2_000_000
            )
        ),
        f"{SCAN_MAX_POINTS} points, own fit": Timed(
            make_global_registration(
                "bufferx", args.preset, repetition_check=False, measure_fit=False, max_points=SCAN_MAX_POINTS
            )
        ),
    }
    names = list(variants)
    scans = {f: read_point_cloud(args.scans / f) for f in pairs[0]}
    first = scans[pairs[0][0]]
    scale = compute_registration_scale(scans[pairs[0][1]], first)
    times = {n: [] for n in names}
    verify = {n: [] for n in names}
    accepted = {n: 0 for n in names}
    poses: dict[str, list[np.ndarray]] = {n: [] for n in names}
    for register in variants.values():  # warm-up: weights loaded, first-call costs paid
        register(first, first)
    for k, (name_i, name_j) in enumerate(pairs):
        for f in (name_i, name_j):
            if f not in scans:
                scans[f] = read_point_cloud(args.scans / f)
        target, source = scans[name_i], scans[name_j]
        for n in names if k % 2 == 0 else names[::-1]:
            register = variants[n]
            t0 = time.perf_counter()
            closure = verify_loop_closure(0, 1, target, source, scale, register)
            verify[n].append(time.perf_counter() - t0)
            times[n].append(register.seconds[-1])
            accepted[n] += int(closure.accepted)
            poses[n].append(np.asarray(closure.T_i_j))
    print(
        f"{len(pairs)} closure pairs of {args.run}, preset {args.preset}, {len(next(iter(scans.values())))} points a scan"
    )
    print("| variant | registration, median [s] | registration, total [s] | verification, total [s] | accepted |")
    print("|---|---:|---:|---:|---:|")
    for n in names:
        print(
            f"| {n} | {np.median(times[n]):.3f} | {sum(times[n]):.1f} | {sum(verify[n]):.1f} | "
            f"{accepted[n]} / {len(pairs)} |"
        )
    gaps = [relative_pose(a, b) for a, b in zip(*(poses[n] for n in names))]
    te = [translation_error(g, np.eye(4)) for g in gaps]
    re = [rotation_error(g, np.eye(4)) for g in gaps]
    print(f"refined poses apart: median {100 * np.median(te):.2f} cm / {np.median(re):.3f} deg, "
          f"largest {100 * max(te):.2f} cm / {max(re):.3f} deg")  # fmt: skip


if __name__ == "__main__":
    main()
