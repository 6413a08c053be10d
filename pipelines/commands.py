"""``bufferx slam`` and ``bufferx map``: loop-closing SLAM on one recording and multi-session mapping of several,
from the command line, on scan folders, KITTI sequences and ROS bags (:mod:`.readers`).

Both are thin layers over the pipelines: :class:`.slam.LoopClosingSLAM` (KISS-ICP odometry, BUFFER-X loop closures,
GTSAM) and :func:`.multi_session.map_sessions` (place recognition, verification, session consensus, one pose
graph). What they add: reading the recording as a stream, a progress bar per stage, a cache in ``OUT/.cache`` that
lets a stopped run start again without redoing odometry or registrations (:mod:`.run_cache`), and the results
written as files other tools read (KITTI and TUM poses, Open3D and g2o pose graphs, PLY map, PNG top view, a summary).
The results are written under temporary names and moved into ``OUT`` at the end, so a run that fails or is stopped
leaves none of its results half-written. Exit codes: 0 done, 1 ``map`` could add no session to the first, 2 bad
input.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Iterator, Optional

import numpy as np
import typer

EXIT_OK, EXIT_NOTHING_ALIGNED, EXIT_BAD_INPUT = 0, 1, 2
CACHE = ".cache"
RESULTS_LIST = "results.json"
"""in ``OUT/.cache``: the files the last finished run wrote (replaced ones from before are removed)"""

INPUT_HELP = (
    "a folder of scans (.ply .pcd .bin .npy ...), a KITTI sequence folder (velodyne/, times.txt, poses), "
    "a ROS 1 .bag or a ROS 2 bag folder (sqlite3 or mcap)"
)


class BadInput(ValueError):
    """Bad input found by the commands themselves (exit code 2)."""


# ------------------------------------------------------------------------------------------------ shared parts
@dataclass
class Track:
    """The scans a command kept of one recording: their indices, names, timestamps and odometry poses."""

    indices: list[int] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    timestamps: list[Optional[float]] = field(default_factory=list)
    odometry: list[np.ndarray] = field(default_factory=list)

    def add(self, frame: Any, pose: np.ndarray) -> None:
        self.indices.append(frame.index)
        self.names.append(frame.name)
        self.timestamps.append(frame.timestamp)
        self.odometry.append(pose)

    def times(self) -> list[float]:
        """The scans' timestamps, or their indices when the recording has none (TUM needs a time per pose)."""
        if any(t is None for t in self.timestamps):
            return [float(k) for k in self.indices]
        return [float(t) for t in self.timestamps]

    @property
    def timed(self) -> bool:
        return bool(self.timestamps) and all(t is not None for t in self.timestamps)


def _console():
    from rich.console import Console

    return Console(stderr=True)


@contextmanager
def _warnings_as_lines(console: Any, collected: list[str]) -> Iterator[None]:
    """Warnings (an unreadable scan skipped, ...) printed as one line each and kept for the summary."""

    from rich.markup import escape

    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())  # one line, however the console is wide or the reason is worded
        collected.append(text)
        console.print(f"[yellow]warning:[/yellow] {escape(text)}", highlight=False, markup=True, soft_wrap=True)

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = show
        yield


def _fail(message: str, code: int = EXIT_BAD_INPUT) -> None:
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(code)


def _open(path: Path, format: str, topic: Optional[str]):
    from .readers import open_recording

    return open_recording(path, format, topic)


def _selection(start: int, stride: int, frames: Optional[int]):
    from .readers import Selection

    return Selection(start, stride, frames)


def _load_config(model: Any, path: Optional[Path]) -> Any:
    """A pydantic settings model from a JSON file, or its defaults."""
    if path is None:
        return model()
    if not path.is_file():
        raise BadInput(f"config file not found: {path}")
    try:
        return model.model_validate_json(path.read_text())
    except ValueError as exc:  # pydantic's ValidationError is a ValueError
        first = str(exc).splitlines()
        raise BadInput(f"{path}: not valid {model.__name__} settings: {' '.join(first[:3])}") from None


def _registration(method: str, preset: str, weights: Optional[str], device: str, cache: Optional[Path]):
    """The global registration, with its results cached in ``cache`` (None: not cached)."""
    from .global_registration import make_global_registration
    from .run_cache import CachedRegistration

    key = json.dumps({"method": method, "preset": preset, "weights": weights}, sort_keys=True)
    return CachedRegistration(make_global_registration(method, preset, weights, device), cache, key)


def _ground_truth(recording: Any, track: Track, gt_file: Optional[Path]) -> Optional[list[np.ndarray]]:
    """Ground-truth ``T_world_sensor`` of each kept scan: from ``gt_file`` (KITTI rows by scan index; TUM rows by
    timestamp when the scans have them, else by index) or the recording's own (a KITTI sequence's poses)."""
    from .sequence import read_trajectory

    if gt_file is None:
        truth = recording.ground_truth
        return None if truth is None else [truth[k] for k in track.indices]
    stamps, poses = read_trajectory(gt_file)
    if stamps is not None and track.timed:
        period = float(np.median(np.diff(stamps))) if len(stamps) > 1 else 1.0
        out = []
        for name, t in zip(track.names, track.times()):
            k = int(np.argmin(np.abs(stamps - t)))
            if abs(stamps[k] - t) > 0.5 * period:
                raise BadInput(f"{gt_file}: no ground-truth pose near scan {name} at {t:.6f} s")
            out.append(poses[k])
        return out
    if max(track.indices) >= len(poses):
        raise BadInput(f"{gt_file}: {len(poses)} poses, but scan {max(track.indices)} is used")
    return [poses[k] for k in track.indices]


class Results:
    """The files of one run, written into ``OUT/.partial-<pid>`` and moved into ``OUT`` by :meth:`commit`."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.tmp = out / f".partial-{os.getpid()}"
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.tmp.mkdir(parents=True)
        self.names: list[str] = []

    def path(self, name: str) -> Path:
        self.names.append(name)
        return self.tmp / name

    def commit(self) -> None:
        listing = self.out / CACHE / RESULTS_LIST
        before = json.loads(listing.read_text()) if listing.is_file() else []
        for name in before:
            if name not in self.names:
                (self.out / name).unlink(missing_ok=True)
        for name in self.names:
            os.replace(self.tmp / name, self.out / name)
        listing.parent.mkdir(parents=True, exist_ok=True)
        listing.write_text(json.dumps(self.names))
        shutil.rmtree(self.tmp, ignore_errors=True)

    def discard(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def finish(self, summary: list[str], notes: list[str], timings: dict[str, float], t_start: float) -> list[str]:
        """Add the times and the file list to ``summary``, write it as ``summary.txt`` (with the warnings) and move
        every result into ``OUT``; returns the summary's lines."""
        summary = summary + [
            _timing_line(timings),
            f"wall time {time.perf_counter() - t_start:.1f} s; results in {self.out}: "
            + " ".join(self.names + ["summary.txt"]),
        ]
        self.path("summary.txt").write_text("\n".join(summary + [f"warning: {n}" for n in notes]) + "\n")
        self.commit()
        return summary

    def __enter__(self) -> "Results":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        self.discard()  # after commit() nothing is left to discard; after an error, the partial results go


def _write_poses_files(results: Results, stem: str, track: Track, poses: list[np.ndarray]) -> None:
    from .sequence import write_poses, write_tum

    write_poses(results.path(f"{stem}_kitti.txt"), poses)
    write_tum(results.path(f"{stem}_tum.txt"), track.times(), poses)


def _write_frames(path: Path, track: Track) -> None:
    rows = ["# row\tscan index\ttimestamp [s]\tscan"]
    for row, (k, t, name) in enumerate(zip(track.indices, track.timestamps, track.names)):
        rows.append(f"{row}\t{k}\t{'' if t is None else f'{t:.9f}'}\t{name}")
    path.write_text("\n".join(rows) + "\n")


def _write_graph(results: Results, graph: Any, stem: str = "pose_graph") -> None:
    from .sequence import write_g2o

    graph.write(results.path(f"{stem}.json"))
    edges = [(e.i, e.j, e.T_i_j, e.information) for e in graph.edges]
    write_g2o(results.path(f"{stem}.g2o"), graph.poses, edges, fixed=[0])


def _timing_line(timings: dict[str, float]) -> str:
    total = sum(timings.values())
    return "time: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + f"; total {total:.1f} s"


def _progress(enabled: bool, console: Any):
    from bufferx_o3d.progress import progress_bar

    return progress_bar(enabled=enabled, console=console)


def _read_timed(frames: Iterator[Any], timings: dict[str, float]) -> Iterator[Any]:
    """The frames of a reader, the time spent reading them added to ``timings['read']``."""
    while True:
        t0 = time.perf_counter()
        try:
            frame = next(frames)
        except StopIteration:
            timings["read"] = timings.get("read", 0.0) + time.perf_counter() - t0
            return
        timings["read"] = timings.get("read", 0.0) + time.perf_counter() - t0
        yield frame


def _errors():
    """The exceptions that mean bad input (one-line error, exit code 2)."""
    from bufferx_o3d.weights import WeightsError

    return (BadInput, ValueError, FileNotFoundError, ImportError, WeightsError, OSError)


# the options both commands take (typer reads the help and the flag from the annotation)
Format = Annotated[str, typer.Option("--format", help="Reader: auto (from each path), folder, kitti or rosbag.")]
Frames = Annotated[Optional[int], typer.Option("--frames", min=1, help="Use at most this many scans of a recording.")]
Start = Annotated[int, typer.Option("--start", min=0, help="First scan to use (0-based index in the recording).")]
Stride = Annotated[int, typer.Option("--stride", min=1, help="Use every this-many-th scan.")]
Method = Annotated[str, typer.Option("--method", help="Global registration of the closures: bufferx or fpfh.")]
Preset = Annotated[str, typer.Option("--preset", help="BUFFER-X preset: accurate, balanced, fast or paper.")]
Weights = Annotated[
    Optional[str],
    typer.Option("--weights", help="BUFFER-X checkpoint file or bundled name (default: the bundled weights)."),
]
Device = Annotated[str, typer.Option("--device", help="cpu, cuda or auto.")]
MapVoxel = Annotated[
    Optional[float],
    typer.Option(
        "--map-voxel",
        min=0.0,
        help="Voxel of the merged map in metres (default: a quarter of the registration voxel); coarsened while "
        "the map has more than --map-points points.",
    ),
]
MapPoints = Annotated[int, typer.Option("--map-points", min=1000, help="Most points in the merged map.")]
Resume = Annotated[
    bool,
    typer.Option(
        "--resume/--no-resume",
        help="Reuse what an earlier run on the same input left in OUT/.cache (odometry, registrations, descriptors).",
    ),
]
Progress = Annotated[bool, typer.Option("--progress/--no-progress", help="Show a progress bar per stage.")]


def _run(runner: Any, args: dict) -> None:
    """Run a command's body: warnings as lines, bad input as one line and exit code 2, the body's exit code."""
    console = _console()
    notes: list[str] = []
    try:
        with _warnings_as_lines(console, notes):
            code = runner(args, console, notes)
    except KeyboardInterrupt:
        _fail("interrupted; the odometry and registrations so far are kept in OUT/.cache: run again to resume", 130)
    except _errors() as exc:
        _fail(str(exc))
    raise typer.Exit(code)


# -------------------------------------------------------------------------------------------------------- slam
def slam(
    input: Path = typer.Argument(..., help=f"The recording: {INPUT_HELP}.", show_default=False),
    out: Path = typer.Option(Path("out/slam"), "--out", "-o", help="Folder for the results and the cache."),
    topic: Optional[str] = typer.Option(
        None, "--topic", help="Point cloud topic of a bag (sensor_msgs/PointCloud2); default: its only one."
    ),
    format: Format = "auto",
    frames: Frames = None,
    start: Start = 0,
    stride: Stride = 1,
    gt: Optional[Path] = typer.Option(
        None,
        "--gt",
        help="Ground-truth poses of the recording's scans (KITTI rows by scan index, or TUM by timestamp) to report "
        "the trajectory error; a KITTI sequence's own poses are used without it.",
    ),
    method: Method = "bufferx",
    preset: Preset = "accurate",
    weights: Weights = None,
    device: Device = "auto",
    query_every: Optional[int] = typer.Option(
        None, "--query-every", min=1, help="Search for loop closures at every this-many-th scan (default: every scan)."
    ),
    keyframe_every: Optional[int] = typer.Option(
        None,
        "--keyframe-every",
        min=1,
        help="Keep every this-many-th used scan as a keyframe: the loop closures' targets and the map's scans "
        "(default: every scan). Every scan gets odometry and a pose; memory grows with the keyframes only.",
    ),
    config: Optional[Path] = typer.Option(
        None,
        "--config",
        help="JSON file of SLAMConfig settings (pose_graph, loop_closure, query_every, keyframe_every); "
        "--query-every and --keyframe-every override.",
    ),
    map_voxel: MapVoxel = None,
    map_points: MapPoints = 2_000_000,
    resume: Resume = True,
    progress: Progress = True,
) -> None:
    """Loop-closing SLAM on one recording: KISS-ICP odometry, BUFFER-X loop closures, a GTSAM pose graph.

    Writes into OUT: poses before and after loop closure (odometry_kitti.txt / odometry_tum.txt,
    poses_kitti.txt / poses_tum.txt; TUM with the scans' timestamps, or their indices when the recording has
    none), frames.txt (which scan each pose row is), closures.txt, the pose graph (pose_graph.json for Open3D,
    pose_graph.g2o), the merged map (map.ply), its top view with both trajectories and the accepted closures
    (map.png) and summary.txt.
    """
    _run(_run_slam, locals())


def _run_slam(a: dict, console: Any, notes: list[str]) -> int:
    from bufferx_o3d.metrics import absolute_trajectory_error

    from .map_view import Track as Line
    from .map_view import render_top_view
    from .mapping import MapBuilder
    from .run_cache import OdometryCache, ReplayOdometry
    from .slam import LoopClosingSLAM, SLAMConfig

    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    recording = _open(a["input"], a["format"], a["topic"])
    selection = _selection(a["start"], a["stride"], a["frames"])
    total = len(selection.indices(len(recording)))
    if total < 2:
        raise BadInput(f"{a['input']}: {total} scan(s) selected of {len(recording)}; SLAM needs at least two")
    cfg = _load_config(SLAMConfig, a["config"])
    for option in ("query_every", "keyframe_every"):
        if a[option] is not None:
            cfg = cfg.model_copy(update={option: a[option]})
    out: Path = a["out"]
    cache = out / CACHE
    key = {"input": recording.fingerprint(), "selection": [selection.start, selection.stride, selection.count]}
    odometry = ReplayOdometry(OdometryCache(cache / "odometry.txt", key, a["resume"]))
    register = _registration(a["method"], a["preset"], a["weights"], a["device"], cache / "registrations")
    console.print(f"{recording.describe()}; scans used: {selection.describe()} ({total})", highlight=False)
    if odometry.cache.resumed:
        console.print(f"resuming: odometry of {odometry.cache.resumed} scans from {cache}", highlight=False)

    slam = LoopClosingSLAM(register, cfg, odometry=odometry)
    track = Track()
    t_loop = time.perf_counter()
    with Results(out) as results:
        with _progress(a["progress"], console) as bar:
            task = bar.add_task("odometry + loop closures", total=total)
            for frame in _read_timed(recording.frames(selection), timings):
                odometry.next_frame(frame.index)
                slam.add_scan(frame.points)
                track.add(frame, slam.odometry_poses[-1])
                bar.update(task, completed=(frame.index - selection.start) // selection.stride + 1)
        if len(track.indices) < 2:
            raise BadInput(f"{a['input']}: {len(track.indices)} readable scan(s); SLAM needs at least two")
        loop = time.perf_counter() - t_loop - timings.get("read", 0.0)
        timings["odometry"] = odometry.seconds
        timings["closure registration"] = register.seconds
        timings["closure refinement + pose graph"] = max(loop - odometry.seconds - register.seconds, 0.0)

        t0 = time.perf_counter()
        poses = slam.poses
        voxel = a["map_voxel"] or slam.scale.voxel_size / 4
        builder = MapBuilder(voxel, a["map_points"])
        with _progress(a["progress"], console) as bar:
            task = bar.add_task("map", total=len(slam.keyframes))
            for k, scan in slam.keyframes.items():
                builder.add(scan, poses[k])
                bar.advance(task)
        map_points = builder.points()
        timings["map"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        from bufferx_o3d.io import write_point_cloud

        _write_poses_files(results, "odometry", track, slam.odometry_poses)
        _write_poses_files(results, "poses", track, poses)
        _write_frames(results.path("frames.txt"), track)
        _write_closures(results.path("closures.txt"), slam.closures, track)
        _write_graph(results, slam.graph)
        write_point_cloud(results.path("map.ply"), map_points, float32=True)
        accepted = [c for c in slam.closures if c.accepted]
        truth = _ground_truth(recording, track, a["gt"])
        lines = []
        if truth is not None:
            T0 = np.linalg.inv(truth[0])
            lines.append(Line("ground truth", np.array([(T0 @ T)[:3, 3] for T in truth]), "#444444", ":", 1.2))
        lines += [
            Line("odometry (before closures)", np.array([T[:3, 3] for T in slam.odometry_poses]), "#ff7f0e", "--"),
            Line("after loop closures", np.array([T[:3, 3] for T in poses]), "#1f77b4"),
        ]
        render_top_view(
            results.path("map.png"),
            map_points,
            lines,
            [(poses[c.i][:3, 3], poses[c.j][:3, 3]) for c in accepted],
            f"accepted loop closures ({len(accepted)})",
            title=f"bufferx slam: {a['input'].name}, {len(poses)} scans, {len(accepted)} loop closures",
        )
        timings["outputs"] = time.perf_counter() - t0

        summary = [
            f"bufferx slam {a['input']}",
            f"input: {recording.describe()}; used {len(poses)} scans ({selection.describe()})"
            + (f", skipped {len(notes)}" if notes else "")
            + ("" if track.timed else "; no timestamps: TUM files give the scan index as the time"),
            f"loop closures: {len(slam.closures)} proposed, {len(accepted)} accepted, "
            f"{len(slam.closures) - len(accepted)} rejected" + _reasons(slam.closures),
        ]
        if truth is not None:
            before = absolute_trajectory_error(slam.odometry_poses, truth)
            after = absolute_trajectory_error(poses, truth)
            summary.append(f"ATE against ground truth (after a rigid alignment): odometry {before:.3f} m, "
                           f"with loop closures {after:.3f} m")  # fmt: skip
        summary += [
            f"map: {len(map_points)} points, voxel {builder.voxel_size:.3f} m, from {len(slam.keyframes)} keyframes",
            f"cache: odometry of {odometry.replayed} scans and {register.reused} registrations reused"
            if odometry.replayed or register.reused
            else f"cache: {cache}",
        ]
        summary = results.finish(summary, notes, timings, t_start)
    typer.echo("\n".join(summary))
    return EXIT_OK


def _reasons(closures: list) -> str:
    """`` (reason: count, ...)`` of the rejected closures."""
    counts: dict[str, int] = {}
    for c in closures:
        if not c.accepted:
            why = c.reason.split(":")[0].split(" < ")[0]
            why = "fitness too low" if why.startswith("fitness") else why
            why = "too few correspondences" if why.endswith("correspondences") else why
            counts[why] = counts.get(why, 0) + 1
    return f" ({', '.join(f'{k}: {v}' for k, v in counts.items())})" if counts else ""


def _write_closures(path: Path, closures: list, track: Track, keyframes: Optional[list] = None) -> None:
    rows = ["# i\tj\tscan i\tscan j\taccepted\tfitness\tinlier_rmse\tcorrespondences\treason"]
    for c in closures:
        rows.append(
            f"{c.i}\t{c.j}\t{track.names[c.i]}\t{track.names[c.j]}\t{int(c.accepted)}\t{c.fitness:.4f}\t"
            f"{c.inlier_rmse:.4f}\t{c.num_correspondences}\t{c.reason}"
        )
    path.write_text("\n".join(rows) + "\n")


# --------------------------------------------------------------------------------------------------------- map
def map_recordings(
    sessions: list[Path] = typer.Argument(
        ...,
        help=f"Two or more recordings of the same place, each {INPUT_HELP}; the first one's frame is the map's.",
        show_default=False,
    ),
    out: Path = typer.Option(Path("out/map"), "--out", "-o", help="Folder for the results and the cache."),
    topic: Optional[str] = typer.Option(
        None, "--topic", help="Point cloud topic of the bags (sensor_msgs/PointCloud2); default: each bag's only one."
    ),
    format: Format = "auto",
    frames: Frames = None,
    start: Start = 0,
    stride: Stride = 1,
    keyframe_every: int = typer.Option(
        1,
        "--keyframe-every",
        min=1,
        help="Keep every this-many-th used scan of a session as a keyframe (place recognition, closures, map); "
        "odometry uses every scan. Memory grows with the keyframes only.",
    ),
    gt: Optional[list[Path]] = typer.Option(
        None,
        "--gt",
        help="Ground-truth poses of a session (KITTI by scan index or TUM by timestamp), given once per session in "
        "order, all in one world frame: the error of each session and of the merged map. Without it a KITTI "
        "sequence's own poses give each session's error.",
    ),
    descriptor: str = typer.Option(
        "bufferx", "--descriptor", help="Place descriptor for the candidates: bufferx or scan_context."
    ),
    candidates: str = typer.Option(
        "retrieval",
        "--candidates",
        help="retrieval (place recognition over every keyframe) or evenly_spaced (keyframes tried pairwise).",
    ),
    budget: Optional[int] = typer.Option(
        None, "--budget", min=1, help="Registrations per session against the map (default: MultiSessionConfig's 16)."
    ),
    engine: str = typer.Option(
        "in-process",
        "--engine",
        help="Where closures are verified: in-process or ray (a local or running cluster; Ray workers use the CPU).",
    ),
    workers: int = typer.Option(2, "--workers", min=1, help="CPUs of the local Ray started by --engine ray."),
    ray_address: Optional[str] = typer.Option(
        None, "--ray-address", help="With --engine ray: join this running Ray cluster (e.g. auto, or host:6379)."
    ),
    method: Method = "bufferx",
    preset: Preset = "accurate",
    weights: Weights = None,
    device: Device = "auto",
    config: Optional[Path] = typer.Option(
        None,
        "--config",
        help='JSON file: {"multi_session": MultiSessionConfig settings, "bufferx_place": BufferXPlaceConfig, '
        '"scan_context": ScanContextConfig}, each optional; --descriptor, --candidates and --budget override.',
    ),
    map_voxel: MapVoxel = None,
    map_points: MapPoints = 2_000_000,
    resume: Resume = True,
    progress: Progress = True,
) -> None:
    """Multi-session mapping: several recordings of one place merged into one map with no initial guess.

    Each session gets KISS-ICP odometry; place recognition over every keyframe proposes closures between a new
    session and the map so far, BUFFER-X verifies them, closures that agree on one alignment at distinct places
    add the session, and one GTSAM pose graph places every session in the first one's frame. A session that
    agrees with nothing is left out and named, with the reason.

    Writes into OUT: each aligned session's poses in the first session's frame (session_<k>_kitti.txt,
    session_<k>_tum.txt; k counts the sessions from 0 in the order given), session_<k>_frames.txt, closures.txt,
    the pose graph (pose_graph.json, pose_graph.g2o), the merged map (map.ply), its top view with each session in
    its own colour and the closures between sessions (map.png) and summary.txt.
    """
    _run(_run_map, locals())


def _map_settings():
    from pydantic import BaseModel, ConfigDict, Field

    from .multi_session import MultiSessionConfig
    from .place_recognition import BufferXPlaceConfig, ScanContextConfig

    class MapSettings(BaseModel):
        """The settings file of ``bufferx map --config``."""

        model_config = ConfigDict(extra="forbid")

        multi_session: MultiSessionConfig = Field(default_factory=MultiSessionConfig)
        bufferx_place: BufferXPlaceConfig = Field(default_factory=BufferXPlaceConfig)
        scan_context: ScanContextConfig = Field(default_factory=ScanContextConfig)

    return MapSettings


def _run_map(a: dict, console: Any, notes: list[str]) -> int:
    from bufferx_o3d.metrics import absolute_trajectory_error
    from bufferx_o3d.transforms import inverse

    from .map_view import SESSION_COLOURS, render_top_view
    from .map_view import Track as Line
    from .mapping import MapBuilder
    from .multi_session import Session, map_sessions
    from .place_recognition import BufferXPlaceDescriptor, ScanContext
    from .run_cache import OdometryCache, ReplayOdometry
    from .verification import RegistrationFactory, make_engine

    paths: list[Path] = list(a["sessions"])
    if len(paths) < 2:
        raise BadInput(f"bufferx map needs two or more sessions, got {len(paths)}")
    if a["gt"] and len(a["gt"]) != len(paths):
        raise BadInput(f"give --gt once per session ({len(paths)}), or not at all; got {len(a['gt'])}")
    for name, value, choices in (
        ("--descriptor", a["descriptor"], ("bufferx", "scan_context")),
        ("--candidates", a["candidates"], ("retrieval", "evenly_spaced")),
        ("--engine", a["engine"], ("in-process", "ray")),
    ):
        if value not in choices:
            raise BadInput(f"{name} {value!r}: choose {' or '.join(choices)}")
    settings = _load_config(_map_settings(), a["config"])
    update = {"place_descriptor": a["descriptor"], "candidates": a["candidates"]}
    if a["budget"] is not None:
        update["max_verifications"] = a["budget"]
    cfg = settings.multi_session.model_copy(update=update)
    timings: dict[str, float] = {}
    t_start = time.perf_counter()
    recordings = [_open(p, a["format"], a["topic"]) for p in paths]
    selection = _selection(a["start"], a["stride"], a["frames"])
    out: Path = a["out"]
    cache = out / CACHE
    register = _registration(a["method"], a["preset"], a["weights"], a["device"], cache / "registrations")
    with Results(out) as results:
        tracks: list[Track] = []
        sessions: list[Session] = []
        replayed = 0
        with _progress(a["progress"], console) as bar:
            for s, recording in enumerate(recordings):
                total = len(selection.indices(len(recording)))
                console.print(f"session {s}: {recording.describe()}; scans used: {selection.describe()} ({total})",
                              highlight=False)  # fmt: skip
                key = {
                    "input": recording.fingerprint(),
                    "selection": [selection.start, selection.stride, selection.count],
                }
                odometry = ReplayOdometry(OdometryCache(cache / f"odometry_session_{s}.txt", key, a["resume"]))
                task = bar.add_task(f"session {s} odometry", total=total)
                track, scans, used = Track(), [], 0
                for frame in _read_timed(recording.frames(selection), timings):
                    odometry.next_frame(frame.index)
                    T = odometry.register(frame.points)
                    if used % a["keyframe_every"] == 0:
                        track.add(frame, T)
                        scans.append(frame.points)
                    used += 1
                    bar.update(task, completed=(frame.index - selection.start) // selection.stride + 1)
                timings["odometry"] = timings.get("odometry", 0.0) + odometry.seconds
                replayed += odometry.replayed
                if not scans:
                    raise BadInput(f"{paths[s]}: no readable scans")
                tracks.append(track)
                sessions.append(Session(scans, track.odometry))

        factory = RegistrationFactory(a["method"], a["preset"], a["weights"], "cpu")
        verifier = make_engine(a["engine"], register, factory, a["workers"], a["ray_address"])
        place = settings.bufferx_place
        if a["weights"] and place.weights is None:
            place = place.model_copy(update={"weights": a["weights"]})
        describer = (
            BufferXPlaceDescriptor(place) if a["descriptor"] == "bufferx" else ScanContext(settings.scan_context)
        )
        t0 = time.perf_counter()
        try:
            with _progress(a["progress"], console) as bar:
                bar.add_task("place recognition + verification + pose graph", total=None)
                result = map_sessions(sessions, register, cfg, engine=verifier, describer=describer,
                                      cache=cache / "descriptors")  # fmt: skip
        finally:
            verifier.close()
        mapping_seconds = time.perf_counter() - t0
        timings.update(result.timings)
        timings["mapping (other)"] = max(mapping_seconds - sum(result.timings.values()), 0.0)
        aligned = result.aligned()

        t0 = time.perf_counter()
        scale = next(iter(result.scales.values()), None)
        if a["map_voxel"]:
            voxel = a["map_voxel"]
        else:
            from .scale import compute_registration_scale

            scale = scale or compute_registration_scale(sessions[0].scans[-1], sessions[0].scans[0])
            voxel = scale.voxel_size / 4
        builder = MapBuilder(voxel, a["map_points"])
        with _progress(a["progress"], console) as bar:
            task = bar.add_task("map", total=sum(len(sessions[s].scans) for s in aligned))
            for s in aligned:
                for scan, T in zip(sessions[s].scans, result.poses[s]):
                    builder.add(scan, T)
                    bar.advance(task)
        map_points = builder.points()
        timings["map"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        from bufferx_o3d.io import write_point_cloud

        for s in aligned:
            _write_poses_files(results, f"session_{s}", tracks[s], result.poses[s])
            _write_frames(results.path(f"session_{s}_frames.txt"), tracks[s])
        _write_map_closures(results.path("closures.txt"), result, tracks)
        _write_graph(results, result.graph)
        write_point_cloud(results.path("map.ply"), map_points, float32=True)

        def position(s: int, k: int) -> np.ndarray:
            return result.poses[s][k][:3, 3]

        # a consensus closure joins map keyframe c.i (result.keyframes names its session and scan) to scan c.j
        inter = [(position(*result.keyframes[c.i]), position(s, c.j)) for s in aligned for c in result.consensus[s]]
        lines = [
            Line(
                f"session {s}: {paths[s].name}",
                np.array([T[:3, 3] for T in result.poses[s]]),
                SESSION_COLOURS[s % len(SESSION_COLOURS)],
            )  # fmt: skip
            for s in aligned
        ]
        render_top_view(
            results.path("map.png"),
            map_points,
            lines,
            inter,
            f"closures between sessions ({len(inter)})",
            title=f"bufferx map: {len(aligned)} of {len(paths)} sessions in the map",
        )
        timings["outputs"] = time.perf_counter() - t0

        summary = [f"bufferx map {' '.join(str(p) for p in paths)}"]
        for s, recording in enumerate(recordings):
            status = "map frame" if s == 0 else ("aligned" if s in aligned else "LEFT OUT")
            n_closures = sum(c.accepted for c in result.closures[s])
            summary.append(
                f"session {s}: {paths[s]} ({recording.format}), {len(tracks[s].indices)} keyframes: {status}"
                + (f", {len(result.consensus[s])} of {n_closures} accepted closures agree" if s in aligned[1:] else "")
                + (f", {n_closures} of {len(result.closures[s])} closures accepted" if s not in aligned else "")
                + (
                    f"; {sum(c.accepted for c in result.revisits[s])} of {len(result.revisits[s])} revisits (closures "
                    "within the session) kept"
                    if result.revisits[s]
                    else ""
                )
            )
        for s, why in sorted(result.unaligned.items()):
            summary.append(f"session {s} left out: it matches no other session ({why})")
        summary += _map_errors(recordings, tracks, result, a["gt"], aligned, absolute_trajectory_error, inverse)
        summary += [
            f"registrations: {result.num_verifications} verified ({a['engine']})"
            + (f"; cache reused odometry of {replayed} scans, {register.reused} registrations" if replayed else ""),
            f"map: {len(map_points)} points, voxel {builder.voxel_size:.3f} m",
        ]
        summary = results.finish(summary, notes, timings, t_start)
    typer.echo("\n".join(summary))
    if len(aligned) < 2:
        typer.echo("error: no session could be added to the first one's map", err=True)
        return EXIT_NOTHING_ALIGNED
    return EXIT_OK


def _map_errors(recordings, tracks, result, gt_files, aligned, ate, inverse) -> list[str]:
    """Lines of trajectory errors against ground truth, where the sessions have it."""
    truths = [_ground_truth(r, t, g) for r, t, g in zip(recordings, tracks, gt_files or [None] * len(tracks))]
    lines = []
    for s in aligned:
        if truths[s] is not None:
            lines.append(f"session {s}: ATE {ate(result.poses[s], truths[s]):.3f} m (after a rigid alignment)")
    if gt_files and truths[0] is not None:  # one world frame: the map's error in the first session's frame
        T0 = inverse(truths[0][0])
        est = [T for s in aligned for T in result.poses[s]]
        ref = [T0 @ T for s in aligned for T in truths[s]]
        lines.append(
            f"merged map: ATE {ate(est, ref, align=False):.3f} m in the first session's frame, "
            f"{ate(est, ref):.3f} m after one rigid alignment"
        )
    return lines


def _write_map_closures(path: Path, result: Any, tracks: list[Track]) -> None:
    rows = ["# session\tmap keyframe (session:scan)\tscan\taccepted\tin consensus\tfitness\tcorrespondences\treason"]
    for s, closures in enumerate(result.closures):
        chosen = {id(c) for c in result.consensus[s]}
        for c in closures:
            m, k = result.keyframes[c.i]
            rows.append(
                f"{s}\t{m}:{tracks[m].names[k]}\t{tracks[s].names[c.j]}\t{int(c.accepted)}\t{int(id(c) in chosen)}\t"
                f"{c.fitness:.4f}\t{c.num_correspondences}\t{c.reason}"
            )
    for s, found in enumerate(result.revisits):
        for c in found:
            rows.append(
                f"{s}\t{s}:{tracks[s].names[c.i]}\t{tracks[s].names[c.j]}\t{int(c.accepted)}\t{int(c.accepted)}\t"
                f"{c.fitness:.4f}\t{c.num_correspondences}\trevisit: {c.reason}"
            )
    path.write_text("\n".join(rows) + "\n")
