"""``bufferx slam`` side by side with KISS-ICP and KISS-SLAM on the same recordings (issue 36, item 7).

Methods (``--methods``), each run as its own process on the same files, as a user runs it:

* ``bufferx-slam``: the ``bufferx slam`` command with its defaults (``python -c "from bufferx_o3d.cli import app;
  app()" slam RECORDING --out DIR``); poses from ``poses_kitti.txt`` / ``frames.txt``, closures from
  ``closures.txt`` and the loop edges of ``pose_graph.json``;
* ``kiss-icp``: ``kiss_icp_pipeline``'s ``OdometryPipeline`` with its default config (odometry only);
* ``kiss-slam``: ``kiss_slam_pipeline``'s ``SlamPipeline`` (kiss-slam 0.0.2, ``pip install
  "bufferx-o3d[slam-peers]"``) with its defaults, and ``kiss-slam-10m`` with ``local_mapper.splitting_distance``
  10 m and ``odometry.preprocessing.max_range`` 50 m (the setting issue 36 found best). Its closures are between
  local maps; each is judged as the relative pose of the two scans the local maps are anchored at.

Recordings (``--recordings``), written once under ``WORK/data`` so every method reads the same files:

* ``handheld-<sensor>`` (``handheld-vlp16``, ``handheld-livox_avia``, ``handheld-os0_128``, ...): the simulated
  handheld walk of :func:`~bufferx_o3d.pipelines.simulation.simulate_handheld` (one building floor, out and back,
  0.5 s between scans, turns up to 100 deg/s), ``--frames`` scans, as a folder of numbered KITTI ``.bin`` scans with
  its ground truth as KITTI poses;
* ``swept-<sensor>``: the same walk as a 10 Hz spinning sensor's scans kept at 2 Hz are shared: each scan bent by
  its 0.1 s sweep (:func:`~bufferx_o3d.pipelines.simulation.sweep_skewed`, a fifth of the motion between scans), a
  folder of PCD files with Ouster-like per-point times (``t``, ns) named by their timestamps;
* ``kitti-lap``: one simulated kitti-like lap with a VLP-16 and 21 scans past its start, the lap of
  ``benchmarks/slam_keyframes.py`` (:func:`~bufferx_o3d.pipelines.simulation.simulate_drives`), 0.1 s a scan;
* ``bag-luminar``, ``bag-sick``: the real ROS 1 bags in ``--bags`` (no ground truth: run time, closures and whether
  the method completes).

Printed per (recording, method) as it finishes, and written to ``OUT/table.md``, ``table.csv`` and ``table.json``
(the runs and the simulated recordings go under ``--work``, default ``OUT``):
ATE after a rigid alignment (:func:`~bufferx_o3d.metrics.absolute_trajectory_error`), closures accepted and how
many of them are right / wrong against ground truth (:func:`~bufferx_o3d.metrics.closure_is_right`: 0.5 m / 2 deg),
wall time, CPU time (user + sys of the method's process and its children) and peak memory (the process's max RSS),
and the recording's duration (scans x period). Resumable: a (recording, method) whose ``WORK/runs/<recording>/
<method>.json`` exists is not run again (``--rerun METHODS`` or deleting the file runs it again); an interrupted
run leaves no such file.

Pin every method to one core and one thread so their CPU times compare::

    taskset -c 1 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 \\
        python benchmarks/slam_vs_kiss.py --out docs/results/slam-vs-kiss   # test seed 9000
    python benchmarks/slam_vs_kiss.py --tuning --recordings handheld-vlp16  # tuning seed 0, for choosing settings
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("bufferx-slam", "kiss-icp", "kiss-slam", "kiss-slam-10m")
RECORDINGS = ("handheld-vlp16", "handheld-livox_avia", "kitti-lap", "bag-luminar", "bag-sick")
BAGS = {"luminar": ("luminar_truck_lz4.bag", None), "sick": ("sick_lms1xx_radar_bz2.bag", "/cloud")}
"""The real bags: file in ``--bags`` and point cloud topic (``None``: the bag's only one)."""
KISS_SLAM_10M = {"local_mapper": {"splitting_distance": 10.0}, "odometry": {"preprocessing": {"max_range": 50.0}}}
HANDHELD_PERIOD, KITTI_PERIOD = 0.5, 0.1  # seconds between scans: the handheld walk's, a 10 Hz spinning LiDAR's
KITTI_LAP_EXTRA = 21  # scans past the lap's start, as in benchmarks/slam_keyframes.py
SWEEP_SECONDS = 0.1  # a swept-<sensor> recording's sweep: a 10 Hz spinning sensor's
SWEPT_START = 1_700_000_000.0  # its first scan's time, the file name of each scan (pcl_ros's bag_to_pcd names)


@dataclass
class Recording:
    """A recording on disk: ``path`` (a scan folder or a bag), its ground truth (KITTI poses by scan index) if any."""

    name: str
    path: str
    scans: int
    period: float
    topic: Optional[str] = None
    gt: Optional[str] = None
    about: str = ""

    @property
    def duration(self) -> float:
        return self.scans * self.period


@dataclass
class Closure:
    """A closure a method verified: ``T`` is ``T_target_source``, the pose of scan ``source`` in scan ``target``'s
    frame (what registering ``source`` onto ``target`` estimates)."""

    target: int
    source: int
    accepted: bool
    T: list


@dataclass
class Row:
    recording: str
    method: str
    scans: int
    duration_s: float
    completed: bool
    exit_code: int
    wall_s: float
    cpu_s: float
    peak_rss_mb: float
    ate_m: Optional[float] = None
    ate_odometry_m: Optional[float] = None
    closures_proposed: Optional[int] = None
    closures_accepted: Optional[int] = None
    closures_right: Optional[int] = None
    closures_wrong: Optional[int] = None
    note: str = ""
    commit: str = ""
    threads: str = ""
    cores: str = ""


# ------------------------------------------------------------------------------------------------- recordings
def prepare(name: str, seed: int, frames: int, data: Path, bags: Path) -> Recording:
    """The recording ``name``, simulated and written under ``data`` on first use (a ``recording.json`` marks a
    complete one), or found in ``bags``."""
    if name.startswith("bag-"):
        return _bag(name, bags)
    if name.startswith(("handheld-", "swept-")):
        folder = data / f"{name}-seed{seed}-{frames}"
    elif name == "kitti-lap":
        folder = data / f"{name}-seed{seed}"
    else:
        raise ValueError(
            f"unknown recording {name!r}; known: {', '.join(RECORDINGS)} (handheld-<any sensor>, swept-<any sensor>)"
        )
    marker = folder / "recording.json"
    if marker.is_file():
        return Recording(**json.loads(marker.read_text()))
    from bufferx_o3d.io import write_point_cloud
    from bufferx_o3d.pipelines.sequence import write_poses
    from bufferx_o3d.pipelines.simulation import lap_frames, simulate_drives, simulate_handheld, sweep_skewed

    if name == "kitti-lap":
        lap = lap_frames("kitti-like", seed)
        drive = simulate_drives("kitti-like", [("vlp16", 0, 0, lap + KITTI_LAP_EXTRA)], seed)[0]
        period, about = KITTI_PERIOD, f"kitti-like lap, VLP-16, {lap} scans a lap + {KITTI_LAP_EXTRA}"
    else:
        sensor = name.removeprefix("handheld-").removeprefix("swept-")
        drive = simulate_handheld(sensor, frames, seed, period=HANDHELD_PERIOD, max_yaw_rate_deg=100.0)
        period, about = HANDHELD_PERIOD, f"handheld walk, {sensor}, yaw rate up to 100 deg/s"
    if folder.exists():
        shutil.rmtree(folder)
    if name.startswith("swept-"):  # as a 10 Hz sensor's scans kept at 2 Hz are shared: PCDs with per-point times
        about += f", each scan bent by its {SWEEP_SECONDS} s sweep ({SWEEP_SECONDS / period:.2f} of the motion between scans)"
        for k, (scan, t) in enumerate(sweep_skewed(drive, SWEEP_SECONDS / period, int(SWEEP_SECONDS * 1e9))):
            stamp = SWEPT_START + k * period
            write_point_cloud(folder / "scans" / f"{stamp:.6f}.pcd", scan, fields={"t": t})
    else:
        for k, scan in enumerate(drive.scans):
            write_point_cloud(folder / "scans" / f"{k:06d}.bin", scan)
    write_poses(folder / "gt_kitti.txt", drive.poses)
    points = np.mean([len(s) for s in drive.scans])
    rec = Recording(
        name, str(folder / "scans"), len(drive.scans), period, None, str(folder / "gt_kitti.txt"),
        f"{about}, seed {seed}, {points:.0f} points a scan",
    )  # fmt: skip
    marker.write_text(json.dumps(asdict(rec), indent=1))
    return rec


def _bag(name: str, bags: Path) -> Recording:
    from bufferx_o3d.pipelines.readers import Selection, open_recording

    key = name.removeprefix("bag-")
    if key not in BAGS:
        raise ValueError(f"unknown bag {name!r}; known: {', '.join('bag-' + k for k in BAGS)}")
    file, topic = BAGS[key]
    path = bags / file
    frames = list(open_recording(path, topic=topic).frames(Selection()))
    stamps = np.array([f.timestamp for f in frames], dtype=np.float64)
    period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 0.0
    points = np.mean([len(f.points) for f in frames])
    return Recording(name, str(path), len(frames), period, topic, None, f"real ROS 1 bag, {points:.0f} points a scan")


# ---------------------------------------------------------------------------------------------------- methods
def command(method: str, rec: Recording, work: Path, slam_args: Sequence[str] = ()) -> list[str]:
    """The method's process: the ``bufferx slam`` CLI itself (with ``slam_args`` added), or this script as a worker
    around a KISS pipeline."""
    if method == "bufferx-slam":
        cmd = [sys.executable, "-c", "from bufferx_o3d.cli import app; app()", "slam", rec.path, "--out", str(work)]
        return cmd + ["--no-progress"] + (["--topic", rec.topic] if rec.topic else []) + list(slam_args)
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", method, rec.path, str(work)]
    return cmd + (["--topic", rec.topic] if rec.topic else [])


def worker(method: str, path: str, work: Path, topic: Optional[str]) -> None:
    """Run a KISS pipeline in this process as its CLI does (dataloader guessed from the path, outputs written
    under ``work``) and write ``poses_kitti.txt`` and ``closures.json`` into ``work``."""
    from kiss_icp.datasets import dataset_factory
    from kiss_icp.tools.cmd import guess_dataloader

    from bufferx_o3d.pipelines.sequence import write_poses

    work.mkdir(parents=True, exist_ok=True)
    os.chdir(work)  # both pipelines write their results under the working directory
    dataloader, data = guess_dataloader(Path(path), default_dataloader="generic")
    dataset = dataset_factory(dataloader=dataloader, data_dir=data, sequence=None, topic=topic, meta=None)
    closures: list[Closure] = []
    if method == "kiss-icp":
        from kiss_icp.pipeline import OdometryPipeline

        pipeline = OdometryPipeline(dataset=dataset, config=None)
        pipeline.run()
    else:
        from kiss_slam.pipeline import SlamPipeline

        config = None
        if method == "kiss-slam-10m":
            import yaml

            config = work / "kiss_slam_10m.yaml"
            config.write_text(yaml.safe_dump(KISS_SLAM_10M))
        pipeline = SlamPipeline(dataset=dataset, config_file=config)
        found = _record_closures(pipeline.kiss_slam.closer)
        pipeline.run()
        lengths = [len(m.local_trajectory) for m in pipeline.kiss_slam.local_map_graph.local_maps()]
        anchor = keypose_scans(lengths)
        closures = [Closure(anchor[q], anchor[r], ok, T) for r, q, ok, T in found if r >= 0]
    write_poses(work / "poses_kitti.txt", list(np.asarray(pipeline.poses)))
    (work / "closures.json").write_text(json.dumps([asdict(c) for c in closures]))


def _record_closures(closer) -> list:
    """Wrap KISS-SLAM's ``LoopCloser.compute`` to keep ``(ref_id, query_id, accepted, T_query_ref)`` of each
    query (``ref_id`` -1: no candidate); its own pipeline keeps only the accepted pairs' ids."""
    found = []
    compute = closer.compute

    def recorded(query_id, points, graph):
        is_good, ref_id, target_id, pose = compute(query_id, points, graph)
        found.append((int(ref_id), int(target_id), bool(is_good), np.asarray(pose).tolist()))
        return is_good, ref_id, target_id, pose

    closer.compute = recorded
    return found


def keypose_scans(lengths: Sequence[int]) -> list[int]:
    """The scan each KISS-SLAM local map is anchored at (its keypose), from the lengths of the local maps'
    ``local_trajectory`` in id order: the first map's trajectory starts with scan 0, every later one with the
    identity of its keypose, the previous map's last scan."""
    anchors, scans = [], 0
    for k, n in enumerate(lengths):
        anchors.append(0 if k == 0 else scans - 1)
        scans += n if k == 0 else n - 1
    return anchors


# ------------------------------------------------------------------------------------------------- evaluation
def read_bufferx_slam(work: Path) -> tuple[list[int], list[np.ndarray], list[np.ndarray], list[Closure]]:
    """``(scan index per pose row, poses, odometry poses, closures)`` of a ``bufferx slam`` output folder."""
    import open3d as o3d

    from bufferx_o3d.pipelines.sequence import read_poses

    frames = _rows(work / "frames.txt")
    indices = [int(r["scan index"]) for r in frames]
    poses, odometry = read_poses(work / "poses_kitti.txt"), read_poses(work / "odometry_kitti.txt")
    graph = o3d.io.read_pose_graph(str(work / "pose_graph.json"))
    if len(graph.nodes) != len(poses):
        raise ValueError(f"{work}: pose graph of {len(graph.nodes)} nodes for {len(poses)} poses")
    loops = {(e.target_node_id, e.source_node_id): np.asarray(e.transformation) for e in graph.edges if e.uncertain}
    closures = []
    for r in _rows(work / "closures.txt"):
        i, j, accepted = int(r["i"]), int(r["j"]), r["accepted"] == "1"
        T = loops.get((i, j))  # only accepted closures are in the graph, as T_i_j: scan j in scan i's frame
        if accepted and T is None:
            raise ValueError(f"{work}: accepted closure ({i}, {j}) is not a loop edge of pose_graph.json")
        closures.append(Closure(indices[i], indices[j], accepted, [] if T is None else T.tolist()))
    return indices, poses, odometry, closures


def _rows(path: Path) -> list[dict]:
    """The tab-separated rows of a ``bufferx slam`` table (``# a\\tb`` header), as dicts."""
    lines = path.read_text().splitlines()
    header = lines[0].lstrip("# ").split("\t")
    return [dict(zip(header, ln.split("\t"))) for ln in lines[1:] if ln.strip()]


def judge(
    closures: Sequence[Closure], gt: Optional[Sequence[np.ndarray]]
) -> tuple[int, int, Optional[int], Optional[int]]:
    """``(proposed, accepted, right, wrong)``; right and wrong are ``None`` without ground truth."""
    from bufferx_o3d.metrics import closure_is_right
    from bufferx_o3d.transforms import relative_pose

    accepted = [c for c in closures if c.accepted]
    if gt is None:
        return len(closures), len(accepted), None, None
    right = sum(closure_is_right(c.T, relative_pose(gt[c.source], gt[c.target])) for c in accepted)
    return len(closures), len(accepted), right, len(accepted) - right


def evaluate(method: str, rec: Recording, work: Path) -> dict:
    """ATE and closure counts of a finished run."""
    from bufferx_o3d.metrics import absolute_trajectory_error
    from bufferx_o3d.pipelines.sequence import read_poses

    gt = read_poses(rec.gt) if rec.gt else None
    odometry, closures = None, []
    if method == "bufferx-slam":
        indices, poses, odometry, closures = read_bufferx_slam(work)
    else:
        poses = read_poses(work / "poses_kitti.txt")
        indices = list(range(len(poses)))
        closures = [Closure(**c) for c in json.loads((work / "closures.json").read_text())]
        if method == "kiss-icp":
            odometry = poses
    out: dict = {"ate_m": None, "ate_odometry_m": None, "note": ""}
    if len(poses) != rec.scans:
        out["note"] = f"{len(poses)} poses for {rec.scans} scans"
    if gt is not None:
        truth = [gt[k] for k in indices]
        out["ate_m"] = absolute_trajectory_error(poses, truth)
        if odometry is not None:
            out["ate_odometry_m"] = absolute_trajectory_error(odometry, truth)
    if method == "kiss-icp":
        out.update(closures_proposed=None, closures_accepted=None, closures_right=None, closures_wrong=None)
    else:
        keys = ("closures_proposed", "closures_accepted", "closures_right", "closures_wrong")
        out.update(zip(keys, judge(closures, gt)))
    return out


# ------------------------------------------------------------------------------------------------------- runs
def run_one(
    method: str, rec: Recording, runs: Path, timeout: float, threads: int, slam_args: Sequence[str] = ()
) -> Row:
    """Run ``method`` on ``rec`` in a fresh folder as a child process; its wall time, CPU time and peak RSS."""
    work = runs / rec.name / method
    if work.exists():
        shutil.rmtree(work)  # a run that was stopped leaves caches that would make the next one faster
    work.mkdir(parents=True)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    env["OPENBLAS_NUM_THREADS"] = str(threads)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    cmd, commit = command(method, rec, work, slam_args), _commit()  # the code that runs, before anything can change it
    (work / "command.txt").write_text(" ".join(cmd) + "\n")
    with open(work / "stdout.txt", "wb") as out, open(work / "stderr.txt", "wb") as err:
        t0 = time.perf_counter()
        child = subprocess.Popen(cmd, stdout=out, stderr=err, env=env, cwd=ROOT)
        code, usage, note = _wait(child, timeout)
        wall = time.perf_counter() - t0
    row = dict(
        recording=rec.name, method=method, scans=rec.scans, duration_s=rec.duration, completed=code == 0,
        exit_code=code, wall_s=wall, cpu_s=usage.ru_utime + usage.ru_stime,
        peak_rss_mb=usage.ru_maxrss / 1024, note=note, commit=commit, threads=str(threads),
        cores=",".join(str(c) for c in sorted(os.sched_getaffinity(0))),
    )  # fmt: skip
    if code == 0:
        try:
            row.update(evaluate(method, rec, work))
        except (OSError, ValueError, KeyError, IndexError) as exc:
            row.update(completed=False, note=f"finished, but its output could not be read: {exc}")
    elif not note:
        tail = (work / "stderr.txt").read_text(errors="replace").strip().splitlines()
        row["note"] = f"exit {code}: {tail[-1][:160] if tail else 'no message'}"
    return Row(**row)


def _wait(child: subprocess.Popen, timeout: float):
    """``(exit code, rusage, note)`` of ``child`` (its own and its waited-for children's), killed after
    ``timeout`` s."""
    start = time.monotonic()
    while True:
        pid, status, usage = os.wait4(child.pid, os.WNOHANG)
        if pid:
            child.returncode = os.waitstatus_to_exitcode(status)
            return child.returncode, usage, ""
        if time.monotonic() - start > timeout:
            child.kill()
            _, status, usage = os.wait4(child.pid, 0)
            child.returncode = os.waitstatus_to_exitcode(status)
            return child.returncode, usage, f"stopped after {timeout:.0f} s"
        time.sleep(0.2)


def _commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True)
        return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")
    except OSError:
        return ""


# ------------------------------------------------------------------------------------------------------ table
COLUMNS = (
    ("recording", "recording"), ("scans", "scans"), ("duration_s", "duration"), ("method", "method"),
    ("completed", "completed"), ("ate_m", "ATE"), ("ate_odometry_m", "ATE odometry"),
    ("closures_accepted", "closures accepted"), ("closures_right", "right"), ("closures_wrong", "wrong"),
    ("wall_s", "wall"), ("cpu_s", "CPU"), ("cpu_per_duration", "CPU / duration"), ("peak_rss_mb", "peak RSS"),
    ("note", "note"),
)  # fmt: skip


def cells(row: Row) -> list[str]:
    """A row's Markdown cells: metres to 3 decimals, seconds to whole ones, '—' where a figure does not apply."""
    d = asdict(row)
    d["cpu_per_duration"] = row.cpu_s / row.duration_s if row.duration_s > 0 else None
    unit = {"ate_m": "{:.3f} m", "ate_odometry_m": "{:.3f} m", "duration_s": "{:.1f} s", "wall_s": "{:.0f} s",
            "cpu_s": "{:.0f} s", "cpu_per_duration": "{:.2f}x", "peak_rss_mb": "{:.0f} MB"}  # fmt: skip
    out = []
    for key, _ in COLUMNS:
        v = d[key]
        if key == "completed":
            out.append("yes" if v else "**no**")
        elif v is None or v == "":
            out.append("—")
        elif key == "closures_wrong" and v:
            out.append(f"**{v}**")
        else:
            out.append(unit[key].format(v) if key in unit else str(v))
    return out


def markdown(rows: Sequence[Row]) -> str:
    lines = ["| " + " | ".join(title for _, title in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    return "\n".join(lines + ["| " + " | ".join(cells(r)) + " |" for r in rows]) + "\n"


def write_tables(rows: Sequence[Row], out: Path) -> None:
    """``table.md``, ``table.csv`` and ``table.json`` of ``rows`` in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(markdown(rows))
    (out / "table.json").write_text(json.dumps([asdict(r) for r in rows], indent=1))
    with open(out / "table.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[field.name for field in fields(Row)])
        writer.writeheader()
        writer.writerows(asdict(r) for r in rows)


# ------------------------------------------------------------------------------------------------------- main
def main(argv=None) -> None:
    from bufferx_o3d.seeds import add_benchmark_seed_arguments, seed_from_args

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_benchmark_seed_arguments(ap)
    ap.add_argument("--recordings", default=",".join(RECORDINGS), help="comma-separated recordings")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    ap.add_argument("--frames", type=int, default=120, help="scans of each handheld recording")
    ap.add_argument("--out", type=Path, default=Path("out/slam-vs-kiss"), help="where table.md / .csv / .json go")
    ap.add_argument("--work", type=Path, default=None, help="the runs/ and simulated data/ (default: OUT)")
    ap.add_argument("--bags", type=Path, default=ROOT.parent / "shared" / "data" / "bags", help="the real bags")
    ap.add_argument("--threads", type=int, default=1, help="OMP / MKL threads of each method's process")
    ap.add_argument("--timeout", type=float, default=7200.0, help="seconds before a method's run is stopped")
    ap.add_argument("--rerun", default="", help="comma-separated methods to run again even where a result exists")
    ap.add_argument(
        "--reevaluate", action="store_true", help="recompute ATE and closures of finished runs from their outputs"
    )
    ap.add_argument(
        "--slam-args",
        default="",
        help='more arguments for bufferx slam, one string (e.g. "--config settings.json" for a variant; give the '
        "variant its own --work and --out)",
    )
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)  # METHOD PATH WORK: one KISS run (internal)
    ap.add_argument("--topic", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        method, path, work = args.worker
        return worker(method, str(Path(path).resolve()), Path(work).resolve(), args.topic)
    seed = seed_from_args(args)
    methods = [m for m in args.methods.split(",") if m]
    rerun = [m for m in args.rerun.split(",") if m]
    for m in methods + rerun:
        if m not in METHODS:
            ap.error(f"unknown method {m!r}; known: {', '.join(METHODS)}")
    out = args.out.resolve()
    work = (args.work or args.out).resolve()
    data, runs = work / "data", work / "runs"
    rows = []
    print(
        f"seed {seed}, handheld {args.frames} scans, {args.threads} thread(s), cores {sorted(os.sched_getaffinity(0))}"
    )
    print(markdown([]), end="", flush=True)
    for name in (r for r in args.recordings.split(",") if r):
        rec = prepare(name, seed, args.frames, data, args.bags)
        print(f"<!-- {rec.name}: {rec.about}; {rec.scans} scans, {rec.duration:.1f} s; {rec.path} -->", flush=True)
        for method in methods:
            result = runs / rec.name / f"{method}.json"
            if result.is_file() and method not in rerun:
                row = Row(**json.loads(result.read_text()))
                if args.reevaluate and row.exit_code == 0:
                    row = Row(**{**asdict(row), "completed": True, **evaluate(method, rec, runs / rec.name / method)})
                    result.write_text(json.dumps(asdict(row), indent=1))
            else:
                row = run_one(method, rec, runs, args.timeout, args.threads, shlex.split(args.slam_args))
                result.write_text(json.dumps(asdict(row), indent=1))
            rows.append(row)
            print("| " + " | ".join(cells(row)) + " |", flush=True)
    write_tables(rows, out)
    print(f"tables: {out / 'table.md'}, table.csv, table.json; runs in {runs}")


if __name__ == "__main__":
    main()
