"""``bufferx map`` as named steps: open the sessions, the settings and the ground truth (all checked before any work),
then, holding ``OUT``, odometry of each session, place recognition, verification and the session consensus
(:func:`.multi_session.map_sessions`), the merged map, the results, the errors against ground truth and the summary.
:meth:`MapRun.run` lists the steps in order."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from .results import Results
from .runs import EXIT_NOTHING_ALIGNED, EXIT_OK, BadInput, Run, ground_truth, odometry_summary
from .sequence import Track
from .writers import write_frames, write_graph, write_map_closures, write_pose_files

CHOICES = {
    "descriptor": ("--descriptor", ("bufferx", "scan_context")),
    "candidates": ("--candidates", ("retrieval", "evenly_spaced")),
    "engine": ("--engine", ("in-process", "ray")),
}
"""the map options that take one of a few words: option name, the words"""


def map_settings() -> Any:
    """The model of the settings file of ``bufferx map --config``."""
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


class MapRun(Run):
    """Multi-session mapping (``options``: those of :func:`.commands.map_recordings`)."""

    command = "map"

    def run(self) -> int:
        self._check_options()
        self._load_settings()
        self._open()
        with self.lock(), Results(self.out) as self.results:
            self.register = self.registration()
            self._run_odometry()
            self._run_mapping()
            self._build_map()
            self._write_results()
            self._run_evaluation()
            self._write_summary()
        self.echo(self.summary)
        if len(self.aligned) < 2:
            self.echo_error("no session could be added to the first one's map")
            return EXIT_NOTHING_ALIGNED
        return EXIT_OK

    # ------------------------------------------------------------------------------------------------ steps
    def _check_options(self) -> None:
        o = self.options
        self.paths: list[Path] = list(o.sessions)
        if len(self.paths) < 2:
            raise BadInput(f"bufferx map needs two or more sessions, got {len(self.paths)}")
        if o.gt and len(o.gt) != len(self.paths):
            raise BadInput(f"give --gt once per session ({len(self.paths)}), or not at all; got {len(o.gt)}")
        for option, (name, choices) in CHOICES.items():
            value = getattr(o, option)
            if value not in choices:
                raise BadInput(f"{name} {value!r}: choose {' or '.join(choices)}")
        self.check_registration_options()

    def _load_settings(self) -> None:
        o = self.options
        self.settings = self.load_config(map_settings(), o.config)
        update = {"place_descriptor": o.descriptor, "candidates": o.candidates}
        if o.budget is not None:
            update["max_verifications"] = o.budget
        self.config = self.settings.multi_session.model_copy(update=update)

    def _open(self) -> None:
        self.recordings = [self.open_recording(p) for p in self.paths]
        self.select = self.selection()
        gt = self.options.gt or [None] * len(self.paths)
        self.truth_files = [self.check_ground_truth(r, self.select, g) for r, g in zip(self.recordings, gt)]

    def _run_odometry(self) -> None:
        """Each session's odometry; every ``--keyframe-every``-th scan kept (its points and pose)."""
        from .multi_session import Session

        select, every = self.select, self.options.keyframe_every
        self.tracks: list[Track] = []
        self.sessions: list[Session] = []
        self.replayed = 0
        self.odometry_lines: list[str] = []
        kiss_configs = []
        with self.progress() as bar:
            for s, recording in enumerate(self.recordings):
                total = len(select.indices(len(recording)))
                self.console.print(f"session {s}: {recording.describe()}; scans used: {select.describe()} ({total})",
                                   highlight=False)  # fmt: skip
                first, frames = self.first_and_rest(recording, select)
                odometry, kiss = self.odometry(recording, select, f"odometry_session_{s}.txt", first.points, {})
                kiss_configs.append(kiss.kiss_config().model_dump(mode="json"))
                task = bar.add_task(f"session {s} odometry", total=total)
                track, scans, used = Track(), [], 0
                keyed: dict[int, int] = {}  # the odometry's count of a keyframe's scan -> its place in scans
                for frame in frames:
                    odometry.next_frame(frame.index)
                    T = odometry.register(frame.points, frame.times, self.scan_time(frame))
                    if used % every == 0:
                        track.add(frame, T)
                        deskewed = odometry.deskewed_scan if frame.times is not None else None
                        keyed[used] = len(scans)
                        scans.append(frame.points if deskewed is None else deskewed)  # without its sweep's motion
                    if frame.times is not None and odometry.redeskew_due:  # the share just estimated: the keyframes
                        # before it, deskewed (the dict made only then: at every frame it would cost O(keyframes))
                        for k, points in odometry.redeskew({k: scans[i] for k, i in keyed.items()}).items():
                            scans[keyed[k]] = points
                    used += 1
                    bar.update(task, completed=(frame.index - select.start) // select.stride + 1)
                self.timings["odometry"] = self.timings.get("odometry", 0.0) + odometry.seconds
                self.odometry_lines += odometry_summary(odometry.live, f"session {s} ")
                self.replayed += odometry.replayed
                if not scans:
                    raise BadInput(f"{self.paths[s]}: no readable scans")
                self.tracks.append(track)
                self.sessions.append(Session(scans, track.odometry))
        self.write_settings(
            map=self.settings.model_dump(mode="json"),
            multi_session=self.config.model_dump(mode="json"),
            kiss_icp=kiss_configs,
        )

    def _run_mapping(self) -> None:
        """Place recognition, verification, session consensus and the pose graph."""
        from .multi_session import map_sessions
        from .place_recognition import BufferXPlaceDescriptor, ScanContext
        from .verification import RegistrationFactory, make_engine

        o = self.options
        factory = RegistrationFactory(o.method, o.preset, o.weights, "cpu", self.repetition_check)
        verifier = make_engine(o.engine, self.register, factory, o.workers, o.ray_address)
        place = self.settings.bufferx_place
        if o.weights and place.weights is None:
            place = place.model_copy(update={"weights": o.weights})
        describer = (
            BufferXPlaceDescriptor(place) if o.descriptor == "bufferx" else ScanContext(self.settings.scan_context)
        )
        t0 = time.perf_counter()
        try:
            with self.progress() as bar:
                bar.add_task("place recognition + verification + pose graph", total=None)
                self.result = map_sessions(self.sessions, self.register, self.config, engine=verifier,
                                           describer=describer, cache=self.cache / "descriptors")  # fmt: skip
        finally:
            verifier.close()
        seconds = time.perf_counter() - t0
        self.timings.update(self.result.timings)
        self.timings["mapping (other)"] = max(seconds - sum(self.result.timings.values()), 0.0)
        self.aligned = self.result.aligned()

    def _build_map(self) -> None:
        from .mapping import MapBuilder

        t0 = time.perf_counter()
        result, sessions = self.result, self.sessions
        scale = next(iter(result.scales.values()), None)
        if self.options.map_voxel:
            voxel = self.options.map_voxel
        else:
            from .scale import compute_registration_scale

            scale = scale or compute_registration_scale(sessions[0].scans[-1], sessions[0].scans[0])
            voxel = scale.voxel_size / 4
        self.builder = MapBuilder(voxel, self.options.map_points)
        with self.progress() as bar:
            task = bar.add_task("map", total=sum(len(sessions[s].scans) for s in self.aligned))
            for s in self.aligned:
                for scan, T in zip(sessions[s].scans, result.poses[s]):
                    self.builder.add(scan, T)
                    bar.advance(task)
        self.map_points = self.builder.points()
        self.timings["map"] = time.perf_counter() - t0

    def _write_results(self) -> None:
        from bufferx_o3d.io import write_point_cloud

        from .map_view import SESSION_COLOURS, Line, render_top_view

        t0 = time.perf_counter()
        results, result, tracks = self.results, self.result, self.tracks
        for s in self.aligned:
            write_pose_files(results, f"session_{s}", tracks[s], result.poses[s])
            write_frames(results, f"session_{s}_frames.txt", tracks[s])
        write_map_closures(results, result, tracks)
        write_graph(results, result.graph)
        write_point_cloud(results.path("map.ply"), self.map_points, float32=True)

        def position(s: int, k: int) -> np.ndarray:
            return result.poses[s][k][:3, 3]

        # a consensus closure joins map keyframe c.i (result.keyframes names its session and scan) to scan c.j
        inter = [
            (position(*result.keyframes[c.i]), position(s, c.j)) for s in self.aligned for c in result.consensus[s]
        ]
        lines = [
            Line(
                f"session {s}: {self.paths[s].name}",
                np.array([T[:3, 3] for T in result.poses[s]]),
                SESSION_COLOURS[s % len(SESSION_COLOURS)],
            )  # fmt: skip
            for s in self.aligned
        ]
        render_top_view(
            results.path("map.png"),
            self.map_points,
            lines,
            inter,
            f"closures between sessions ({len(inter)})",
            title=f"bufferx map: {len(self.aligned)} of {len(self.paths)} sessions in the map",
        )
        self.timings["outputs"] = time.perf_counter() - t0

    def _run_evaluation(self) -> None:
        """Lines of trajectory errors against ground truth, where the sessions have it."""
        from bufferx_o3d.metrics import absolute_trajectory_error as ate
        from bufferx_o3d.transforms import inverse

        gt_files, result, aligned = self.options.gt, self.result, self.aligned
        files = gt_files or [None] * len(self.tracks)
        truths = [ground_truth(*x) for x in zip(self.recordings, self.tracks, files, self.truth_files)]
        self.errors: list[str] = []
        for s in aligned:
            if truths[s] is not None:
                self.errors.append(
                    f"session {s}: ATE {ate(result.poses[s], truths[s]):.3f} m (after a rigid alignment)"
                )
        if gt_files and truths[0] is not None:  # one world frame: the map's error in the first session's frame
            T0 = inverse(truths[0][0])
            est = [T for s in aligned for T in result.poses[s]]
            ref = [T0 @ T for s in aligned for T in truths[s]]
            self.errors.append(
                f"merged map: ATE {ate(est, ref, align=False):.3f} m in the first session's frame, "
                f"{ate(est, ref):.3f} m after one rigid alignment"
            )

    def _write_summary(self) -> None:
        o, result, aligned = self.options, self.result, self.aligned
        summary = [f"bufferx map {' '.join(str(p) for p in self.paths)}"]
        for s, recording in enumerate(self.recordings):
            status = "map frame" if s == 0 else ("aligned" if s in aligned else "LEFT OUT")
            n_closures = sum(c.accepted for c in result.closures[s])
            summary.append(
                f"session {s}: {self.paths[s]} ({recording.format}), {len(self.tracks[s].indices)} keyframes: {status}"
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
        summary += self.odometry_lines
        summary += self.errors
        summary += [
            f"registrations: {result.num_verifications} verified ({o.engine})"
            + (
                f"; cache reused odometry of {self.replayed} scans, {self.register.reused} registrations"
                if self.replayed
                else ""
            ),
            f"map: {len(self.map_points)} points, voxel {self.builder.voxel_size:.3f} m",
        ]
        self.summary = self.results.finish(summary, self.notes, self.timings, self.t_start)
