"""What :class:`.slam_run.SlamRun` and :class:`.map_run.MapRun` share: the options of a command, its recordings
read as streams, its settings files and ground truth (checked before any work), the one run per output folder
(:meth:`Run.lock`), the cached global registration and odometry (:mod:`.run_cache`), progress bars and the time
each stage took."""

from __future__ import annotations

import functools
import json
import os
import shutil
import time
import warnings
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterator, Optional

import numpy as np

from .results import CACHE, RESULTS_LIST
from .sequence import Track, associate_trajectory, read_trajectory

EXIT_OK, EXIT_NOTHING_ALIGNED, EXIT_BAD_INPUT, EXIT_INTERNAL_ERROR = 0, 1, 2, 3
LOCK = "lock"
"""in ``OUT/.cache``: held (``flock``) by the run writing into ``OUT``, with its process id"""
REGISTRATION_METHODS = ("bufferx", "fpfh")
PRESETS = ("accurate", "balanced", "fast", "paper")
DEVICES = ("auto", "cpu", "cuda")


@functools.lru_cache(maxsize=1)
def _malloc_trim() -> Any:
    import ctypes

    try:
        return ctypes.CDLL(None).malloc_trim  # glibc's; other C libraries have none
    except (OSError, AttributeError, TypeError):
        return None


def release_freed_memory() -> bool:
    """Hand the pages of the C heap that hold nothing any more back to the system (glibc's ``malloc_trim``);
    whether the C library could. A BUFFER-X registration frees its hundreds of megabytes of temporaries into
    the heap, where they stay the process's (resident) between uses, scattered among the few allocations that
    live on; after each one, the heap of ``bufferx slam`` on a 120-scan walk grew to 330 MB free beside 180 MB
    in use. The pages come back zeroed when next touched; nothing computed changes."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True


class BadInput(ValueError):
    """Bad input found by the commands themselves (exit code 2)."""


class Run:
    """One run of a command: ``options`` are the command's options by name (``options.out``: the output folder),
    ``console`` gets the progress and ``notes`` collects the warnings shown (for the summary). Subclasses define
    :meth:`run`, a sequence of named steps, and return the exit code."""

    def __init__(self, options: SimpleNamespace, console: Any, notes: list[str]) -> None:
        self.options = options
        self.console = console
        self.notes = notes
        self.timings: dict[str, float] = {}
        self.t_start = time.perf_counter()
        self.out = Path(options.out)
        self.cache = self.out / CACHE

    command = ""
    """the command's name (``slam``, ``map``)"""

    def run(self) -> int:
        raise NotImplementedError

    # ---------------------------------------------------------------------------------------------- inputs
    def open_recording(self, path: Path) -> Any:
        from .readers import open_recording

        return open_recording(path, self.options.format, self.options.topic)

    def selection(self) -> Any:
        from .readers import Selection

        return Selection(self.options.start, self.options.stride, self.options.frames)

    @staticmethod
    def load_config(model: Any, path: Optional[Path]) -> Any:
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

    def check_registration_options(self) -> None:
        """``--method``, ``--preset`` and ``--device`` are words the registration knows."""
        o = self.options
        for name, value, choices in (
            ("--method", o.method, REGISTRATION_METHODS),
            ("--preset", o.preset, PRESETS),
            ("--device", o.device, DEVICES),
        ):
            if value not in choices:
                raise BadInput(f"{name} {value!r}: choose {', '.join(choices)}")

    def check_ground_truth(self, recording: Any, selection: Any, gt_file: Optional[Path]) -> Optional[tuple]:
        """Read ``--gt`` before any work, so that a typo costs nothing: the file exists and parses, and it has a
        pose for every selected scan (by index for KITTI rows or scans without times; by timestamp where the scans'
        times are known before reading them). Returns ``(timestamps or None, poses)``, or ``None`` without a file."""
        if gt_file is None:
            return None
        if not Path(gt_file).is_file():
            raise BadInput(f"--gt {gt_file}: file not found")
        try:
            stamps, poses = read_trajectory(gt_file)
        except ValueError as exc:
            raise BadInput(f"--gt {gt_file}: not a KITTI or TUM trajectory: {exc}") from None
        indices = list(selection.indices(len(recording)))
        times = [recording.timestamp(k) for k in indices]
        probe = Track(indices, [f"{k}" for k in indices], times)
        if stamps is not None and not probe.timed and recording.stamps_in_messages:
            return stamps, poses  # a bag's scans have their times in the messages: matched once they are read
        try:
            associate_trajectory(stamps, poses, probe, f"--gt {gt_file}")
        except ValueError as exc:
            raise BadInput(str(exc)) from None
        return stamps, poses

    # ------------------------------------------------------------------------------------------ the work
    @contextmanager
    def lock(self) -> Iterator[None]:
        """Hold ``OUT/.cache/lock`` (``flock``, with this process's id in it) while the run writes into ``OUT``: a
        second run on the same ``OUT`` is refused (bad input); with ``--no-resume`` the cache is emptied then."""
        import fcntl

        self.cache.mkdir(parents=True, exist_ok=True)
        f = (self.cache / LOCK).open("a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise BadInput(
                f"{self.out} is in use by another bufferx run (process {holder}); wait for it to end or choose "
                "another --out"
            ) from None
        try:
            f.seek(0)
            f.truncate()
            f.write(f"{os.getpid()}\n")
            f.flush()
            if not self.options.resume:
                self._empty_cache()
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()

    def _empty_cache(self) -> None:
        """``--no-resume``: nothing an earlier run left is reused (odometry, registrations, descriptors)."""
        for entry in self.cache.iterdir():
            if entry.name in (LOCK, RESULTS_LIST):
                continue
            if entry.is_dir():
                shutil.rmtree(entry)
            else:
                entry.unlink()

    @property
    def repetition_check(self) -> bool:
        """Whether the closures' registration runs BUFFER-X's repetition check: only where the closures do not
        check free space (``loop_closure.max_free_space_violation`` None). On the tuning pairs the free-space check
        rejected every wrong pose the repetition check refused (and those it let through), and no right pose
        depended on it; it costs a quarter of a registration of a spinning LiDAR's scans (docs/slam-cli.md)."""
        closures = getattr(getattr(self, "config", None), "loop_closure", None)
        return closures is None or closures.max_free_space_violation is None

    def registration(self) -> Any:
        """The global registration of the closures, its results cached in ``OUT/.cache/registrations`` under a
        key of its resolved settings (:func:`.global_registration.registration_settings`)."""
        from .global_registration import make_global_registration, registration_settings
        from .run_cache import CachedRegistration

        o, rep = self.options, self.repetition_check
        # the closures refine the pose and score it themselves (verify_loop_closure): no fit measured here
        self.registration_settings = registration_settings(o.method, o.preset, o.weights, o.device, rep, False)
        key = json.dumps(self.registration_settings, sort_keys=True)
        register = make_global_registration(
            o.method, o.preset, o.weights, o.device, repetition_check=rep, measure_fit=False
        )
        return CachedRegistration(register, self.cache / "registrations", key)

    def odometry_config(self, first_scan: np.ndarray) -> Any:
        """The odometry settings of a recording (:class:`.odometry.OdometryConfig`: the command's ``config.odometry``
        where it has one, else the defaults), resolved once on its first scan."""
        from .odometry import OdometryConfig

        settings = getattr(getattr(self, "config", None), "odometry", None) or OdometryConfig()
        return settings.resolve(first_scan)

    def scan_time(self, frame: Any) -> Optional[float]:
        """A scan's time in seconds, for the odometry's deskewing: the recording's timestamp, else its index in the
        recording times the odometry's ``scan_period`` where one is set (``None`` otherwise)."""
        if frame.timestamp is not None:
            return frame.timestamp
        period = getattr(getattr(getattr(self, "config", None), "odometry", None), "scan_period", None)
        return frame.index * period if period else None

    def make_odometry(self, settings: Any) -> Any:
        """A fresh odometry (``register(scan) -> T_world_sensor``) with the resolved ``settings``: at the first scan,
        or after the poses a cache replayed."""
        from .odometry import KissOdometry

        return KissOdometry(settings)

    def odometry(self, recording: Any, selection: Any, cache_name: str, first_scan: np.ndarray, settings: dict):
        """``(odometry, KISS-ICP config)`` of ``recording``: :meth:`make_odometry` with :meth:`odometry_config` of
        ``first_scan``, its poses cached in ``OUT/.cache/<cache_name>`` and replayed when the recording, the
        selection, the package version, ``settings`` (what else the odometry depends on), the KISS-ICP config and
        the step check's re-registration (:func:`.global_registration.registration_settings`: its preset's settings,
        precision, weights) and the deskewing rule are the ones the cache was made for."""
        from bufferx_o3d import __version__

        from .global_registration import registration_settings
        from .odometry import DESKEW_RULE
        from .run_cache import OdometryCache, ReplayOdometry

        kiss = self.odometry_config(first_scan)
        rescue = (
            registration_settings(
                "bufferx",
                kiss.rescue_preset,
                repetition_check=False,
                measure_fit=False,
                max_points=kiss.rescue_max_points,
            )
            if kiss.safety_net
            else None
        )
        key = {
            "input": recording.fingerprint(),
            "selection": [selection.start, selection.stride, selection.count],
            "version": __version__,
            "settings": settings,
            "odometry": kiss.model_dump(mode="json"),
            "kiss_icp": kiss.kiss_config().model_dump(mode="json"),
            "rescue": rescue,
            "deskew": DESKEW_RULE,
        }
        cache = OdometryCache(self.cache / cache_name, key, self.options.resume)
        replay = ReplayOdometry(
            cache, lambda: self.make_odometry(kiss), deskew=kiss.deskew, estimate=kiss.estimate_sweep_share
        )
        return replay, kiss

    def write_settings(self, **resolved: Any) -> None:
        """``OUT/settings.json`` (into ``self.results``): the command, its options, the registration's resolved
        settings and ``resolved`` (the settings models, the KISS-ICP configs)."""
        from .writers import write_settings

        options = {"command": self.command, "options": vars(self.options)}
        write_settings(self.results, {**options, "registration": self.registration_settings, **resolved})

    def first_and_rest(self, recording: Any, selection: Any) -> tuple[Any, Iterator[Any]]:
        """The first readable selected frame of ``recording`` and an iterator over all of them (that one first)."""
        frames = self.read_timed(recording.frames(selection))
        first = next(frames, None)
        if first is None:
            raise BadInput(f"{recording.path}: no readable scans")

        def again() -> Iterator[Any]:
            yield first
            yield from frames

        return first, again()

    @staticmethod
    def echo(lines: list[str]) -> None:
        """The summary on stdout."""
        import typer

        typer.echo("\n".join(lines))

    @staticmethod
    def echo_error(message: str) -> None:
        """One line on stderr: ``error: message``."""
        import typer

        typer.echo(f"error: {' '.join(str(message).split())}", err=True)

    def progress(self) -> Any:
        from bufferx_o3d.progress import progress_bar

        return progress_bar(enabled=self.options.progress, console=self.console)

    def read_timed(self, frames: Iterator[Any]) -> Iterator[Any]:
        """The frames of a reader, the time spent reading them added to ``timings['read']``."""
        while True:
            t0 = time.perf_counter()
            try:
                frame = next(frames)
            except StopIteration:
                self.timings["read"] = self.timings.get("read", 0.0) + time.perf_counter() - t0
                return
            self.timings["read"] = self.timings.get("read", 0.0) + time.perf_counter() - t0
            yield frame


def ground_truth(recording: Any, track: Track, gt_file: Any, trajectory: Optional[tuple]) -> Optional[list]:
    """Ground-truth ``T_world_sensor`` of each scan of ``track``: from ``trajectory`` (``gt_file`` read by
    :meth:`Run.check_ground_truth`: KITTI rows by scan index; TUM rows by timestamp when the scans have them, else by
    index) or the recording's own (a KITTI sequence's poses). A scan it has no pose for is warned about (the
    results are written all the same) and gives ``None``."""
    if trajectory is None:
        truth = recording.ground_truth
        return None if truth is None else [truth[k] for k in track.indices]
    try:
        return associate_trajectory(*trajectory, track, f"--gt {gt_file}")
    except ValueError as exc:
        warnings.warn(f"no trajectory error: {exc}", UserWarning)
        return None


def odometry_summary(odometry: Any, label: str = "") -> list[str]:
    """The summary's lines on a live odometry (``None``: every pose replayed from the cache, no line): what its step
    check flagged and how each flagged step was repaired, and how the scans with per-point times were deskewed;
    ``label`` starts each line (``'session 1 '`` in ``bufferx map``)."""
    if odometry is None:
        return []
    lines = []
    settings = getattr(odometry, "settings", None)
    if settings is not None and settings.safety_net:
        lines.append(
            f"odometry: {len(odometry.suspects)} of {max(len(odometry.fits), 1)} steps flagged by the step check, "
            f"{len(getattr(odometry, 'turned', ()))} repaired by the turn search "
            f"({getattr(odometry, 'turn_seconds', 0.0):.1f} s), "
            f"{len(odometry.rescued)} re-registered by BUFFER-X {settings.rescue_preset} "
            f"({odometry.rescue_seconds:.1f} s), {len(getattr(odometry, 'unrepaired', ()))} not trusted"
        )
    lines += deskew_summary(odometry)
    return [label + line for line in lines]


def deskew_summary(odometry: Any) -> list[str]:
    """How the odometry deskewed the scans that have per-point times (no line where none has them)."""
    shares, skipped = getattr(odometry, "sweep_shares", []), getattr(odometry, "not_deskewed", [])
    lines = []
    if shares:
        lines.append(
            f"deskew: {len(shares)} scans deskewed with their per-point times, each sweep spanning a median "
            f"{np.median(shares):.2f} of the time since the scan before"
        )
    estimated = getattr(odometry, "estimated_share", None)
    if estimated is not None:
        lines.append(
            f"deskew: the sweep's share of the motion between scans estimated from the scans' turning steps: "
            f"{estimated:.2f} (the recording does not say how far apart its scans are)"
        )
    if skipped:
        lines.append(
            f"deskew: {len(skipped)} scans with per-point times not deskewed: the time between scans is unknown "
            "(no timestamps, and point times relative to their sweep; --scan-period gives it)"
            + (", before the estimate" if estimated is not None else "")
        )
    return lines
