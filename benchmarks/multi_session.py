"""Multi-session mapping on simulated drives with revisits: evenly spaced keyframes vs place-recognition candidates.

Sessions (one scene of a vehicle preset, each a lap later and further along the loop, each with another
LiDAR; a session longer than what is left of a lap wraps round the loop), plus one session driven in a
different scene that shares no place with the others:

    S0  vlp16    lap 0, frames [0, F)
    S1  os0_128  lap 1, frames [0.6 F, 1.6 F)     overlaps S0
    S2  os2_128  lap 2, frames [1.3 F, 2.3 F)     overlaps S1 (and S0 where the loop wraps)
    S3  vlp16    another scene                    must be reported unaligned

With ``--routes shared`` the three same-scene sessions instead take their own routes through the street grid and
share one stretch of street (0.4 ``--frames`` metres; see :func:`shared_route_spec`): S0 reaches it after 0.6 of
its drive, S1 after 0.23, S2 after 0.12 and drives it the other way, so that each session overlaps the others
along only part of its length (plus wherever their own routes cross by chance).

Every session gets KISS-ICP odometry; :func:`bufferx_o3d.pipelines.multi_session.map_sessions` merges them with
candidates from (a) evenly spaced keyframes, (b) Scan Context retrieval, (c) BUFFER-X place descriptors,
verification by BUFFER-X ('fast' preset) + refinement + the rejection tests. Printed per method: place
recognition recall@1 / @5 (a query keyframe counts when a keyframe of an earlier overlapping session lies within
``--threshold`` m of it; hit when a retrieved one does), sessions handled correctly (merged where it meets the
other sessions: median error < 1 m of its scans' positions relative to the nearest keyframe of another
session, see :func:`overlap_error`; the foreign session: left out), ATE of the merged map (aligned sessions after
one rigid alignment to ground truth, as ATE is usually defined; also without it, in S0's first-scan frame, with the
rotation that alignment needed: a map frame that hangs on one scan's attitude tilts the whole map with that
scan's odometry error), registrations and time. Scans, odometry and descriptors are cached under ``--cache`` (resumable).

    python benchmarks/multi_session.py --frames 100 --seed 0          # tuning seed
    python benchmarks/multi_session.py --frames 300 --seed 6000 --engine ray --workers 2
    python benchmarks/multi_session.py --frames 300 --seed 9000 --preset wod-like --sensors os1_64,hdl64e,vlp16
    python benchmarks/multi_session.py --frames 300 --seed 0 --routes shared --verification-cache
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

METHODS = ("evenly_spaced", "scan_context", "bufferx")
CORRECT_T = 1.0  # metres: median overlap error of a session merged correctly


SENSORS = ("vlp16", "os0_128", "os2_128")


def sessions_spec(frames: int, sensors: tuple[str, ...] = SENSORS) -> list[tuple[str, int, int, int]]:
    return [
        (sensors[0], 0, 0, frames),
        (sensors[1], 1, int(0.6 * frames), frames),
        (sensors[2], 2, int(1.3 * frames), frames),
    ]


def shared_route_spec(frames: int, sensors: tuple[str, ...] = SENSORS) -> list[tuple[str, float, int, bool]]:
    """``--routes shared``: three drives of ``frames`` scans (about a metre each) through one street grid that
    share one stretch of about ``0.4 frames`` metres and otherwise take their own random routes. S0 reaches it
    after 0.6 of its drive, S1 after 0.23, S2 after 0.12 and drives it the other way. The offsets put the
    evenly spaced keyframes (every quarter of a drive) of S1 about 30-38 m from S0's along the shared stretch
    (measured from ground truth on tuning seeds 0-2), so that pairs of them rarely show the same place; where
    the drives' own routes meet by chance, they overlap there too."""
    return [
        (sensors[0], 0.6 * frames, frames, False),
        (sensors[1], 0.23 * frames, frames, False),
        (sensors[2], 0.12 * frames, frames, True),
    ]


def load_or_simulate(
    preset: str, frames: int, seed: int, cache: Path, sensors: tuple[str, ...] = SENSORS, routes: str = "laps"
):
    """Scans, ground truth and KISS-ICP odometry of the four sessions (cached as .npz)."""
    from bufferx_o3d.pipelines.odometry import compute_odometry
    from bufferx_o3d.pipelines.simulation import simulate_drives, simulate_shared_route_drives

    tag = "" if tuple(sensors) == SENSORS else "-" + "-".join(sensors)
    tag += "" if routes == "laps" else f"-{routes}"
    path = cache / f"sessions-{preset}-{frames}-{seed}{tag}.npz"
    if path.is_file():
        z = np.load(path)
        n = int(z["count"])
        return [
            (
                [z[f"s{s}_scan{k}"] for k in range(int(z[f"s{s}_n"]))],
                list(z[f"s{s}_gt"]),
                list(z[f"s{s}_odo"]),
                str(z[f"s{s}_sensor"]),
            )
            for s in range(n)
        ]
    if routes == "laps":
        drives = simulate_drives(preset, sessions_spec(frames, sensors), seed)
    else:
        drives = simulate_shared_route_drives(preset, shared_route_spec(frames, sensors), seed, 0.4 * frames)
    drives += simulate_drives(preset, [(sensors[0], 0, 0, frames)], seed + 500)  # another scene (another seed)
    out, arrays = [], {"count": len(drives)}
    for s, d in enumerate(drives):
        odo = compute_odometry(d.scans)
        out.append((d.scans, d.poses, odo, d.sensor))
        arrays.update({f"s{s}_n": len(d.scans), f"s{s}_gt": np.stack(d.poses), f"s{s}_odo": np.stack(odo)})
        arrays[f"s{s}_sensor"] = d.sensor
        arrays.update({f"s{s}_scan{k}": x.astype(np.float32) for k, x in enumerate(d.scans)})
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(path.with_suffix(".tmp.npz"), **arrays)
    path.with_suffix(".tmp.npz").replace(path)
    # the scans as stored (float32), so that a first run and a cached rerun see the same bytes (and descriptors)
    return [([x.astype(np.float32) for x in s], g, o, n) for s, g, o, n in out]


def recall(describer, data, sessions, cache: Path, threshold: float, foreign: int) -> tuple[float, float, int]:
    """Recall@1 / @5 of the queries of sessions 1.. against all keyframes of the earlier (same-scene) sessions."""
    from bufferx_o3d.pipelines.place_recognition import describe_scans, retrieve

    describer = describer.for_reference(sessions[0].scans[0])
    descs = [describer.session_normalize(describe_scans(describer, s.scans, cache)) for s in sessions]
    hits1 = hits5 = total = 0
    for s in range(1, len(sessions)):
        if s == foreign:
            continue
        earlier = [m for m in range(s) if m != foreign]
        db = np.concatenate([descs[m] for m in earlier])
        pos_db = np.concatenate([[T[:3, 3] for T in data[m][1]] for m in earlier])
        pos_q = np.array([T[:3, 3] for T in data[s][1]])
        dist = np.linalg.norm(pos_q[:, None] - pos_db[None], axis=2)
        has = dist.min(axis=1) < threshold
        idx, _ = retrieve(describer, descs[s], db, 5)
        hit = dist[np.arange(len(pos_q))[:, None], idx] < threshold
        hits1 += int(hit[has, 0].sum())
        hits5 += int(hit[has].any(axis=1).sum())
        total += int(has.sum())
    return hits1 / max(total, 1), hits5 / max(total, 1), total


def overlap_error(result, data, s: int, foreign: int, threshold: float) -> float:
    """Median error (m) of session ``s``'s scan positions relative to the nearest keyframe of another mapped
    session, over its scans within ``threshold`` m of one (ground truth): is the map merged right where the
    sessions meet? (Unlike the error at a session's first pose, it does not count the odometry drift of the
    map's first session, which no inter-session closure can remove.)"""
    others = [m for m in result.aligned() if m not in (s, foreign)]
    gt_pos = np.concatenate([[T[:3, 3] for T in data[m][1]] for m in others])
    est = [T for m in others for T in result.poses[m]]
    gt = [T for m in others for T in data[m][1]]
    errs = []
    for j, (T_gt, T_est) in enumerate(zip(data[s][1], result.poses[s])):
        d = np.linalg.norm(gt_pos - T_gt[:3, 3], axis=1)
        k = int(d.argmin())
        if d[k] < threshold:
            rel_gt = np.linalg.solve(gt[k], T_gt)[:3, 3]
            rel_est = np.linalg.solve(est[k], T_est)[:3, 3]
            errs.append(np.linalg.norm(rel_gt - rel_est))
    return float(np.median(errs)) if errs else float("inf")


def evaluate(method: str, data, args, engine, register, cache: Path) -> dict:
    from bufferx_o3d.metrics import absolute_trajectory_error, align_trajectories, registration_error
    from bufferx_o3d.pipelines.multi_session import MultiSessionConfig, Session, map_sessions
    from bufferx_o3d.pipelines.place_recognition import make_place_describer
    from bufferx_o3d.pipelines.session_consensus import span
    from bufferx_o3d.transforms import inverse, rotation_error

    sessions = [Session(scans, odo) for scans, _, odo, _ in data]
    foreign = len(sessions) - 1
    common = {} if args.place_separation is None else {"consensus_place_separation": args.place_separation}
    if method == "evenly_spaced":
        cfg = MultiSessionConfig(candidates="evenly_spaced", keyframes_per_session=args.keyframes, **common)
        describer = None
    else:
        cfg = MultiSessionConfig(
            place_descriptor=method, max_verifications=args.budget, revisits_per_session=args.revisits, **common
        )
        describer = make_place_describer(method)
    t0 = time.perf_counter()
    result = map_sessions(sessions, register, cfg, engine=engine, describer=describer, cache=cache)
    seconds = time.perf_counter() - t0
    gt0 = data[0][1][0]
    correct, errors = 0, {}
    for s in range(1, len(sessions)):
        if s == foreign:
            correct += result.T_map_session[s] is None
            errors[s] = "unaligned" if result.T_map_session[s] is None else "wrongly aligned"
            continue
        if result.T_map_session[s] is None:
            errors[s] = "unaligned"
            continue
        err = overlap_error(result, data, s, foreign, args.threshold)
        correct += err < CORRECT_T
        align = registration_error(result.T_map_session[s], inverse(gt0) @ data[s][1][0])
        errors[s] = f"overlap {err:.2f} m, first pose {align.rte:.2f} m / {align.rre:.2f} deg"
    spans = {}
    for s in result.aligned()[1:]:
        at = [
            (result.poses[m][k][:3, 3], sessions[s].poses[c.j][:3, 3])
            for c in result.consensus[s]
            for m, k in [result.keyframes[c.i]]
        ]
        spans[s] = round(span(range(len(at)), at), 1)
    mapped = [s for s in result.aligned() if s != foreign]
    truth = {s: [inverse(gt0) @ T for T in data[s][1]] for s in mapped}  # ground truth in S0's first-scan frame
    est = [T for s in mapped for T in result.poses[s]]
    ref = [T for s in mapped for T in truth[s]]
    by_session = {s: absolute_trajectory_error(result.poses[s], truth[s], align=True) for s in mapped}
    tilt = align_trajectories(np.array([T[:3, 3] for T in est]), np.array([T[:3, 3] for T in ref]))
    row = {
        "method": method,
        "correct": correct,
        "sessions": len(sessions) - 1,
        "ate": absolute_trajectory_error(est, ref, align=True),
        "ate_first_scan_frame": absolute_trajectory_error(est, ref, align=False),
        "ate_by_session": by_session,  # each session's poses alone after its own rigid alignment
        "alignment_deg": rotation_error(tilt, np.eye(4)),
        "ate_sessions": len(mapped),
        "registrations": result.num_verifications,
        "accepted": sum(c.accepted for cs in result.closures for c in cs),
        "consensus": sum(len(cs) for cs in result.consensus),
        "revisits": sum(len(cs) for cs in result.revisits),
        "revisits_accepted": sum(c.accepted for cs in result.revisits for c in cs),
        "seconds": seconds,
        "timings": result.timings,
        "errors": errors,
        "consensus_span_m": spans,
        "unaligned": {str(k): v for k, v in result.unaligned.items()},
        "closures": [[(c.i, c.j, c.accepted, round(c.fitness, 3), c.reason) for c in cs] for cs in result.closures],
        "revisit_closures": [
            [(c.i, c.j, c.accepted, round(c.fitness, 3), c.reason) for c in cs] for cs in result.revisits
        ],
        "closure_poses": [[np.round(c.T_i_j, 9).tolist() for c in cs] for cs in result.closures + result.revisits],
    }
    if describer is not None:
        row["recall1"], row["recall5"], row["queries"] = recall(
            describer, data, sessions, cache, args.threshold, foreign
        )
    return row


def engine_throughput(data, jobs_count: int, workers: int) -> list[dict]:
    """The same verification jobs (S1's best BUFFER-X-descriptor candidates against S0) in process and on local
    Ray with 1 and ``workers`` workers: jobs per second, identical decisions, and the peak RSS of a worker."""
    import ray

    from bufferx_o3d.pipelines.global_registration import make_global_registration
    from bufferx_o3d.pipelines.loop_closure import LoopClosureConfig
    from bufferx_o3d.pipelines.multi_session import retrieval_jobs
    from bufferx_o3d.pipelines.place_recognition import BufferXPlaceDescriptor, describe_scans
    from bufferx_o3d.pipelines.scale import compute_registration_scale
    from bufferx_o3d.pipelines.verification import InProcessEngine, RayEngine, RegistrationFactory

    a, b = data[0][0], data[1][0]
    describer = BufferXPlaceDescriptor().for_reference(a[0])
    da, db = (describer.session_normalize(describe_scans(describer, s, CACHE[0])) for s in (a, b))
    jobs = retrieval_jobs(describer, db, da, 1, jobs_count)
    targets, sources = {j.i: a[j.i] for j in jobs}, {j.j: b[j.j] for j in jobs}
    scale = compute_registration_scale(sources[jobs[0].j], targets[jobs[0].i])
    cfg = LoopClosureConfig()
    rows = []
    t0 = time.perf_counter()
    reference = InProcessEngine(make_global_registration("bufferx", "fast", device="cpu")).verify(
        jobs, targets, sources, scale, cfg
    )
    rows.append({"engine": "in-process", "workers": 1, "seconds": time.perf_counter() - t0, "identical": True})
    for n in sorted({1, workers}):
        ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False, object_store_memory=256 * 2**20)
        try:
            t0 = time.perf_counter()
            got = RayEngine(RegistrationFactory("bufferx", "fast"), num_workers=n).verify(
                jobs, targets, sources, scale, cfg
            )
            seconds = time.perf_counter() - t0
            rss = ray.get(ray.remote(num_cpus=1)(_worker_rss).remote(sources[jobs[0].j], targets[jobs[0].i]))
        finally:
            ray.shutdown()
        same = all(
            (x.accepted, x.reason, x.num_correspondences) == (y.accepted, y.reason, y.num_correspondences)
            and np.allclose(x.T_i_j, y.T_i_j, rtol=0, atol=1e-9)
            for x, y in zip(got, reference)
        )
        rows.append({"engine": "ray", "workers": n, "seconds": seconds, "identical": same, "worker_rss_mb": rss})
    for r in rows:
        r["jobs"] = len(jobs)
        r["jobs_per_s"] = len(jobs) / r["seconds"]
    return rows


def _worker_rss(source: np.ndarray, target: np.ndarray) -> float:
    """Peak RSS (MB) of a Ray worker that built BUFFER-X 'fast' and registered one pair of scans."""
    import resource

    from bufferx_o3d.pipelines.verification import RegistrationFactory

    RegistrationFactory("bufferx", "fast")()(source, target)
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


CACHE: list[Path] = []


def verification_settings(config) -> str:
    """The loop-closure settings a verification between sessions depends on (fitness, correspondences,
    refinement), as JSON: the sanity bound and the consistency test decide afterwards, so a change to them
    reuses the cached verifications."""
    return config.model_dump_json(include={"min_fitness", "min_correspondences", "refinement"})


class CachedEngine:
    """Verification results kept on disk (``--verification-cache``), keyed by both scans' bytes, the scale, the
    verification settings (:func:`verification_settings`) and the registration (method, preset, a digest of its weights): a rerun that changes only how closures are judged afterwards (consensus,
    places) re-verifies nothing. A closure depends only on those inputs (see
    :mod:`bufferx_o3d.pipelines.verification`), so the cached one is the one the engine would return."""

    def __init__(self, engine, folder: Path, registration: str):
        self.engine, self.folder, self.registration = engine, folder, registration
        folder.mkdir(parents=True, exist_ok=True)

    def _key(self, target, source, scale, config) -> str:
        import hashlib

        h = hashlib.sha1()
        for x in (target, source):
            h.update(np.ascontiguousarray(x, dtype=np.float64).tobytes())
        h.update(repr(scale).encode() + verification_settings(config).encode() + self.registration.encode())
        return h.hexdigest()

    def verify(self, jobs, targets, sources, scale, config):
        from dataclasses import replace

        from bufferx_o3d.pipelines.loop_closure import LoopClosure

        keys = [self._key(targets[job.i], sources[job.j], scale, config) for job in jobs]
        found, missing = {}, []
        for job, key in zip(jobs, keys):
            path = self.folder / f"{key}.json"
            if path.is_file():
                d = json.loads(path.read_text())
                found[key] = replace(LoopClosure(**d), T_i_j=np.array(d["T_i_j"]))  # i, j: set on return
            else:
                missing.append((job, key))
        if missing:
            for (job, key), c in zip(
                missing, self.engine.verify([m[0] for m in missing], targets, sources, scale, config)
            ):
                found[key] = c
                d = {
                    f: getattr(c, f)
                    for f in ("i", "j", "fitness", "inlier_rmse", "num_correspondences", "accepted", "reason")
                }
                (self.folder / f"{key}.json").write_text(json.dumps({**d, "T_i_j": np.asarray(c.T_i_j).tolist()}))
        return [replace(found[key], i=job.i, j=job.j) for job, key in zip(jobs, keys)]

    def close(self) -> None:
        self.engine.close()


def table(rows: list[dict], args) -> str:
    lines = [
        "| candidates | recall@1 | recall@5 | sessions correct | ATE | ATE in S0's first-scan frame | "
        "registrations (accepted) | time |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        rec = (f"{r['recall1']:.2f}", f"{r['recall5']:.2f}") if "recall1" in r else ("-", "-")
        revisits = f", revisits {r['revisits']} ({r['revisits_accepted']})" if r.get("revisits") else ""
        lines.append(
            f"| {r['method']} | {rec[0]} | {rec[1]} | {r['correct']} / {r['sessions']} | {r['ate']:.3f} m | "
            f"{r['ate_first_scan_frame']:.3f} m ({r['alignment_deg']:.2f} deg) | "
            f"{r['registrations']} (between sessions {r['accepted']}, consensus {r['consensus']}{revisits}) | "
            f"{r['seconds']:.0f} s (descriptors {r['timings']['descriptors']:.0f} s) |"
        )
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="kitti-like")
    parser.add_argument("--frames", type=int, default=100, help="scans per session")
    parser.add_argument("--sensors", default=",".join(SENSORS), help="the three sessions' LiDARs (S3: the first)")
    parser.add_argument(
        "--routes",
        choices=["laps", "shared"],
        default="laps",
        help="laps: every session laps the same loop (they overlap along most of it); shared: the sessions share "
        "one stretch of street of 0.4 x --frames metres and take their own routes elsewhere",
    )
    parser.add_argument(
        "--place-separation", type=float, default=None, help="consensus_place_separation (m; default: the config's)"
    )
    parser.add_argument("--seed", type=int, default=0, help="scene seed (tuning: 0-999, 5000-8999)")
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--keyframes", type=int, default=5, help="evenly_spaced: keyframes per session")
    parser.add_argument("--budget", type=int, default=16, help="retrieval: registrations per session")
    parser.add_argument(
        "--revisits", type=int, default=16, help="retrieval: registrations per session for its revisits"
    )
    parser.add_argument("--threshold", type=float, default=5.0, help="recall: metres to a true match")
    parser.add_argument("--engine", choices=["in-process", "ray"], default="in-process")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--cache", default="out/bench_multi_session")
    parser.add_argument(
        "--verification-cache", action="store_true", help="keep verification results under --cache and reuse them"
    )
    parser.add_argument("--out", default=None, help="JSON lines file for the rows (default: in --cache)")
    parser.add_argument("--engine-throughput", type=int, default=0, help="instead: time N verification jobs per engine")
    args = parser.parse_args(argv)

    import torch

    from bufferx_o3d.pipelines.global_registration import make_global_registration
    from bufferx_o3d.pipelines.verification import RegistrationFactory, make_engine

    torch.set_num_threads(1)
    cache = Path(args.cache)
    t0 = time.perf_counter()
    sensors = tuple(args.sensors.split(","))
    if len(sensors) != 3:
        parser.error("--sensors takes three sensor names")
    data = load_or_simulate(args.preset, args.frames, args.seed, cache, sensors, args.routes)
    CACHE.append(cache / "descriptors")
    if args.engine_throughput:
        rows = engine_throughput(data, args.engine_throughput, max(args.workers, 2))
        with (cache / f"throughput-{args.preset}-{args.frames}-{args.seed}.jsonl").open("a") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
        print("| engine | workers | jobs | time | jobs / s | closures identical | worker peak RSS |")
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            rss = f"{r['worker_rss_mb']:.0f} MB" if "worker_rss_mb" in r else "-"
            print(
                f"| {r['engine']} | {r['workers']} | {r['jobs']} | {r['seconds']:.1f} s | {r['jobs_per_s']:.2f} | "
                f"{'yes' if r['identical'] else 'NO'} | {rss} |"
            )
        return
    print(
        f"{len(data)} sessions ({', '.join(f'{d[3]}: {len(d[0])}' for d in data)}) in {time.perf_counter() - t0:.0f} s"
    )
    factory = RegistrationFactory("bufferx", "fast")
    register = make_global_registration("bufferx", "fast", device="cpu") if args.engine == "in-process" else None
    engine = make_engine(args.engine, register, factory, args.workers)
    if args.verification_cache:
        import hashlib

        from bufferx_o3d.weights import resolve_weights

        weights = hashlib.sha1(resolve_weights(None).read_bytes()).hexdigest()  # the registration's default weights
        engine = CachedEngine(engine, cache / "verifications", f"bufferx-fast-{weights}")
    tag = "" if args.routes == "laps" else f"-{args.routes}"
    out = (
        Path(args.out) if args.out else cache / f"rows-{args.preset}{tag}-{args.frames}-{args.seed}-{args.engine}.jsonl"
    )
    rows = []
    for method in args.methods.split(",") if args.methods else []:
        row = evaluate(method, data, args, engine, register, cache / "descriptors")
        row.update(preset=args.preset, frames=args.frames, seed=args.seed, engine=args.engine, workers=args.workers)
        row.update(routes=args.routes, place_separation=args.place_separation)
        row["sensors"] = [d[3] for d in data]
        rows.append(row)
        with out.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(
            f"{method}: {row['correct']}/{row['sessions']} correct, ATE {row['ate']:.3f} m "
            f"(first-scan frame {row['ate_first_scan_frame']:.3f} m), {row['errors']}",
            flush=True,
        )
    engine.close()
    print(
        f"\n{args.preset}, routes {args.routes}, {args.frames} scans per session, seed {args.seed}, engine {args.engine}\n"
    )
    print(table(rows, args))


if __name__ == "__main__":
    main()
