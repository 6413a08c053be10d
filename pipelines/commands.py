"""``bufferx slam`` and ``bufferx map``: loop-closing SLAM on one recording and multi-session mapping of several,
from the command line, on scan folders, KITTI sequences and ROS bags (:mod:`.readers`).

This module is the command line only: the options, and how errors and warnings are shown. The runs themselves are
:class:`.slam_run.SlamRun` and :class:`.map_run.MapRun`, made of named steps over the pipelines
(:class:`.slam.LoopClosingSLAM`, :func:`.multi_session.map_sessions`); the cache that lets a stopped run start
again is :mod:`.run_cache`, the output folder written at once :mod:`.results`, the result files :mod:`.writers`.
Exit codes: 0 done, 1 ``map`` could add no session to the first, 2 bad input (a one-line error naming it), 3 an
internal error (one line and a hint: ``BUFFERX_TRACEBACK=1`` shows the traceback), 130 interrupted.
"""

from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Annotated, Any, Iterator, Optional

import typer

from .runs import EXIT_BAD_INPUT, EXIT_INTERNAL_ERROR, BadInput

TRACEBACK_ENV = "BUFFERX_TRACEBACK"
"""set (to anything but 0 or empty) to see an internal error's traceback instead of its one line"""

INPUT_HELP = (
    "a folder of scans (.ply .pcd .bin .npy ...), a KITTI sequence folder (velodyne/, times.txt, poses), "
    "a ROS 1 .bag or a ROS 2 bag folder (sqlite3 or mcap)"
)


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


def _bad_input():
    """The exceptions that mean bad input (one-line error, exit code 2): what the runs find wrong with their options
    and settings (:class:`.runs.BadInput`), recordings no reader can read (:class:`.readers.RecordingError`), weights
    that are missing or do not fit, a missing optional dependency, and paths that are not there or not allowed.
    Anything else is an internal error (exit code 3)."""
    from bufferx_o3d.optional import MissingDependency
    from bufferx_o3d.weights import WeightsError

    from .readers import RecordingError

    return (
        BadInput,
        RecordingError,
        WeightsError,
        MissingDependency,
        FileNotFoundError,
        NotADirectoryError,
        IsADirectoryError,
        PermissionError,
    )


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


def _run(run: type, options: dict) -> None:
    """Run a command (a :class:`.runs.Run` subclass): warnings as lines, bad input as one line and exit code 2, an
    internal error as one line with a hint and exit code 3, else the run's exit code."""
    console = _console()
    notes: list[str] = []
    try:
        with _warnings_as_lines(console, notes):
            # the command's locals() hold its options and the run class it imported, which is no option
            given = {name: value for name, value in options.items() if value is not run}
            code = run(SimpleNamespace(**given), console, notes).run()
    except KeyboardInterrupt:
        _fail("interrupted; the odometry and registrations so far are kept in OUT/.cache: run again to resume", 130)
    except _bad_input() as exc:
        _fail(str(exc))
    except Exception as exc:
        if os.environ.get(TRACEBACK_ENV, "") not in ("", "0"):
            raise
        _fail(
            f"internal error: {type(exc).__name__}: {exc} (a bug, not your input: re-run with {TRACEBACK_ENV}=1 to "
            "see the traceback, and report it)",
            EXIT_INTERNAL_ERROR,
        )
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
    preset: Annotated[
        str,
        typer.Option(
            "--preset",
            help="BUFFER-X preset of the loop closures: fast (default: a closure a second of recording and more), "
            "balanced, accurate or paper.",
        ),
    ] = "fast",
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
    max_range: Optional[float] = typer.Option(
        None, "--max-range", min=0.0, help="Odometry: farthest range used, metres (default: KISS-ICP's 100)."
    ),
    min_range: Optional[float] = typer.Option(
        None, "--min-range", min=0.0, help="Odometry: returns closer than this are dropped, metres (default 0)."
    ),
    voxel_size: Optional[float] = typer.Option(
        None,
        "--voxel-size",
        min=0.0,
        help="Odometry: KISS-ICP's voxel, metres (default: from the first scan, "
        "a hundredth of its farthest return, at least a tenth of its median range, at most 1).",
    ),
    deskew: Optional[bool] = typer.Option(
        None, "--deskew/--no-deskew", help="Odometry: motion-compensate scans that carry per-point times (default: on)."
    ),
    scan_period: Optional[float] = typer.Option(
        None,
        "--scan-period",
        min=0.0,
        help="Odometry: seconds from one scan to the next, to deskew a recording without timestamps (a folder of "
        "full0.pcd ...; default: the recording's timestamps, and no deskewing without them).",
    ),
    safety_net: Optional[bool] = typer.Option(
        None,
        "--safety-net/--no-safety-net",
        help="Odometry: check every KISS-ICP step and re-register a failed one by BUFFER-X (default: on).",
    ),
    config: Optional[Path] = typer.Option(
        None,
        "--config",
        help="JSON file of SLAMConfig settings (odometry, pose_graph, loop_closure, query_every, query_spacing, "
        "keyframe_every); the options above override.",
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
    from .slam_run import SlamRun

    _run(SlamRun, locals())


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
    from .map_run import MapRun

    _run(MapRun, locals())
