"""Loop-closure acceptance against odometry drift: the consistency rule (PCM) against the odometry-drift gate.

One simulated lap (kitti-like, a VLP-16; the drive goes on 21 scans past its start). Three true revisits (scans
``lap + k`` onto scans ``k``, k = 0, 6, 12) are registered once (BUFFER-X 'fast' + refinement) and six wrong
closures injected as confident as the best of them (three random poses, three look-alike places:
:func:`bufferx_o3d.pipelines.simulation.injected_wrong_closures`). Ground truth is turned into odometry drifting
0-35 % of the path in translation and yaw (a share that :func:`drifted_odometry` applies; what it gives
depends on the loop's shape, so the position error where the lap closes is printed as the end-point error) (:func:`~bufferx_o3d.pipelines.simulation.drifted_odometry`), and at
every drift both rules decide which of the nine closures enter the pose graph (LM, Cauchy on closures):

* ``gate``: each closure alone against odometry, 0.5 m / 5 deg plus 2 % / 0.1 deg per metre of the path between
  its two scans (the test before ``closure_consistency``; every closure that passes enters the graph);
* ``pcm``: the default: the sanity bound (5 m + 30 %), then the largest mutually consistent set.

Printed per drift and rule: closures accepted / right / wrong, the largest robust weight a wrong closure kept in
the graph, and the ATE (m) of odometry and of the optimized graph.

    python benchmarks/loop_closure_drift.py --seed 9000       # test seed
    python benchmarks/loop_closure_drift.py --seed 0          # the lap tests/test_loop_closure_drift.py uses
"""

from __future__ import annotations

import argparse
import time

import numpy as np

DRIFTS = "0,0.005,0.02,0.05,0.1,0.2,0.35"
REVISITS = (0, 6, 12)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=9000, help="scene seed (tuning: 0-999, test: 9000)")
    parser.add_argument("--preset", default="kitti-like")
    parser.add_argument("--sensor", default="vlp16")
    parser.add_argument("--method", choices=["bufferx", "fpfh"], default="bufferx")
    parser.add_argument(
        "--drifts", default=DRIFTS, help="drift_odometry's drift shares; the end-point error each gives is printed"
    )
    args = parser.parse_args(argv)

    import torch

    from bufferx_o3d.metrics import absolute_trajectory_error
    from bufferx_o3d.pipelines.closure_consistency import select_consistent
    from bufferx_o3d.pipelines.global_registration import global_registration_for_example
    from bufferx_o3d.pipelines.loop_closure import (
        LoopClosureConfig,
        odometry_consistency_inputs,
        odometry_inconsistency,
        path_lengths,
        verify_loop_closure,
    )
    from bufferx_o3d.pipelines.pose_graph import PoseGraph
    from bufferx_o3d.pipelines.scale import compute_registration_scale
    from bufferx_o3d.pipelines.simulation import drifted_odometry, injected_wrong_closures, lap_frames, simulate_drives

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    lap = lap_frames(args.preset, args.seed)
    drive = simulate_drives(args.preset, [(args.sensor, 0, 0, lap + 21)], args.seed)[0]
    register = global_registration_for_example(args.method, True, None)
    scale = compute_registration_scale(drive.scans[1], drive.scans[0])
    true = [verify_loop_closure(k, lap + k, drive.scans[k], drive.scans[lap + k], scale, register) for k in REVISITS]
    verified = [c for c in true if c.accepted]
    print(
        f"{args.preset} seed {args.seed}: {len(drive.scans)} scans, one lap {lap} scans "
        f"({path_lengths(drive.poses)[lap]:.0f} m); true revisits verified {len(verified)} of {len(true)} "
        f"(fitness {', '.join(f'{c.fitness:.2f}' for c in true)}), {time.perf_counter() - t0:.0f} s"
    )
    if not verified:
        raise SystemExit("no true revisit passed verification: nothing to compare")
    wrong = injected_wrong_closures(drive.poses, max(verified, key=lambda c: c.fitness))
    closures = verified + wrong
    right = {(c.i, c.j) for c in verified}
    gate = LoopClosureConfig(
        drift_bound_translation=0.5,
        drift_bound_rotation_deg=5.0,
        drift_bound_per_metre=0.02,
        drift_bound_deg_per_metre=0.1,
    )
    print(
        "\n| drift | end-point error | rule | accepted of 9 | right (of {n}) | wrong | largest weight of a wrong "
        "closure | ATE odometry | ATE with closures |".format(n=len(verified))
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for drift in (float(d) for d in args.drifts.split(",")):
        odometry = drifted_odometry(drive.poses, drift)
        lengths = path_lengths(odometry)
        end = np.linalg.norm(odometry[lap][:3, 3] - drive.poses[lap][:3, 3]) / lengths[lap]
        before = absolute_trajectory_error(odometry, drive.poses)
        for rule in ("gate", "pcm"):
            cfg = gate if rule == "gate" else LoopClosureConfig()
            checked = []
            for c in closures:
                T_odo, travelled = odometry_consistency_inputs(odometry, c.i, c.j)
                problem = odometry_inconsistency(c.T_i_j, T_odo, travelled, cfg)
                checked.append(c if not problem else type(c)(**{**c.__dict__, "accepted": False, "reason": problem}))
            if rule == "pcm":
                checked = select_consistent(checked, odometry, lengths, cfg.consistency)
            graph = PoseGraph.from_odometry(odometry, checked)
            estimate = graph.optimize()
            after = absolute_trajectory_error([estimate[k] for k in range(len(odometry))], drive.poses)
            kept = [c for c in checked if c.accepted]
            weights = [graph.edge_weight(e) for e in graph.edges if e.kind == "loop" and (e.i, e.j) not in right]
            n_right = sum((c.i, c.j) in right for c in kept)
            print(
                f"| {100 * drift:.1f} % | {100 * end:.1f} % | {rule} | {len(kept)} | {n_right} | {len(kept) - n_right} | "
                f"{max(weights) if weights else 0.0:.3f} | {before:.3f} m | {after:.3f} m |"
            )


if __name__ == "__main__":
    main()
