"""What :class:`.slam_run.SlamRun` and :class:`.map_run.MapRun` share: the options of a command, its recordings
read as streams, its settings files, the cached global registration and odometry (:mod:`.run_cache`), progress bars
and the time each stage took."""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterator, Optional

import numpy as np

from .results import CACHE
from .sequence import Track, associate_trajectory, read_trajectory

EXIT_OK, EXIT_NOTHING_ALIGNED, EXIT_BAD_INPUT = 0, 1, 2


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

    # ------------------------------------------------------------------------------------------ the work
    def registration(self) -> Any:
        """The global registration of the closures, its results cached in ``OUT/.cache/registrations``."""
        from .global_registration import make_global_registration
        from .run_cache import CachedRegistration

        o = self.options
        key = json.dumps({"method": o.method, "preset": o.preset, "weights": o.weights}, sort_keys=True)
        register = make_global_registration(o.method, o.preset, o.weights, o.device)
        return CachedRegistration(register, self.cache / "registrations", key)

    def odometry(self, recording: Any, selection: Any, cache_name: str) -> Any:
        """KISS-ICP odometry of ``recording`` with its poses cached in ``OUT/.cache/<cache_name>`` (replayed when
        the recording and the selection are the ones the cache was made for)."""
        from .run_cache import OdometryCache, ReplayOdometry

        key = {"input": recording.fingerprint(), "selection": [selection.start, selection.stride, selection.count]}
        return ReplayOdometry(OdometryCache(self.cache / cache_name, key, self.options.resume))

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


def ground_truth(recording: Any, track: Track, gt_file: Any) -> Optional[list[np.ndarray]]:
    """Ground-truth ``T_world_sensor`` of each scan of ``track``: from ``gt_file`` (KITTI rows by scan index; TUM
    rows by timestamp when the scans have them, else by index) or the recording's own (a KITTI sequence's poses)."""
    if gt_file is None:
        truth = recording.ground_truth
        return None if truth is None else [truth[k] for k in track.indices]
    stamps, poses = read_trajectory(gt_file)
    try:
        return associate_trajectory(stamps, poses, track, str(gt_file))
    except ValueError as exc:
        raise BadInput(str(exc)) from None
