"""``bufferx slam`` as named steps (KISS-ICP's ``OdometryPipeline.run()`` is the model): open the recording, the
settings and the ground truth (all checked before any work), then, holding ``OUT``, run odometry and loop closures
over the stream, build the map, write the results, evaluate against ground truth and write the summary.
:meth:`SlamRun.run` lists the steps in order; :meth:`SlamRun._odometry` builds the odometry from the settings."""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from .results import Results
from .runs import EXIT_OK, BadInput, Run, ground_truth, odometry_summary, release_freed_memory
from .sequence import Track
from .writers import write_closures, write_frames, write_graph, write_pose_files


class SlamRun(Run):
    """Loop-closing SLAM on one recording (``options``: those of :func:`.commands.slam`)."""

    command = "slam"

    def run(self) -> int:
        self._open()
        self._load_settings()
        self.truth_file = self.check_ground_truth(self.recording, self.select, self.options.gt)
        with self.lock(), Results(self.out) as self.results:
            self._run_pipeline()
            self._build_map()
            self._write_results()
            self._run_evaluation()
            self._write_summary()
        self.echo(self.summary)
        return EXIT_OK

    # ------------------------------------------------------------------------------------------------ steps
    def _open(self) -> None:
        o = self.options
        self.recording = self.open_recording(o.input)
        self.select = self.selection()
        self.total = len(self.select.indices(len(self.recording)))
        if self.total < 2:
            raise BadInput(
                f"{o.input}: {self.total} scan(s) selected of {len(self.recording)}; SLAM needs at least two"
            )

    def _load_settings(self) -> None:
        from .slam import SLAMConfig

        self.check_registration_options()
        cfg = self.load_config(SLAMConfig, self.options.config)
        for option in ("query_every", "keyframe_every"):
            if getattr(self.options, option) is not None:
                cfg = cfg.model_copy(update={option: getattr(self.options, option)})
        names = ("max_range", "min_range", "voxel_size", "deskew", "scan_period", "safety_net")
        given = {k: getattr(self.options, k) for k in names}
        odometry = cfg.odometry.model_copy(update={k: v for k, v in given.items() if v is not None})
        try:
            odometry = type(cfg.odometry).model_validate(odometry.model_dump())
        except ValueError as exc:  # pydantic's ValidationError: an option out of its range (--voxel-size 0)
            errors = getattr(exc, "errors", lambda: [])()
            what = "; ".join(f"--{'-'.join(map(str, e['loc'])).replace('_', '-')}: {e['msg']}" for e in errors)
            raise BadInput(f"odometry settings: {what or exc}") from None
        self.config = cfg.model_copy(update={"odometry": odometry})

    def _run_pipeline(self) -> None:
        """Odometry and loop closures, scan by scan as the recording streams."""
        from .slam import LoopClosingSLAM

        self.register = self.registration()
        self.console.print(f"{self.recording.describe()}; scans used: {self.select.describe()} ({self.total})",
                           highlight=False)  # fmt: skip
        t_loop = time.perf_counter()
        first, frames = self.first_and_rest(self.recording, self.select)
        self._odometry(first.points)
        if self.odometry_run.cache.resumed:
            self.console.print(f"resuming: odometry of {self.odometry_run.cache.resumed} scans from {self.cache}",
                               highlight=False)  # fmt: skip
        self.slam = LoopClosingSLAM(self.register, self.config, odometry=self.odometry_run)
        self.track = Track()
        select = self.select
        with self.progress() as bar:
            task = bar.add_task("odometry + loop closures", total=self.total)
            for frame in frames:
                self.odometry_run.next_frame(frame.index)
                registrations = self._registrations()
                self.slam.add_scan(frame.points, frame.times, self.scan_time(frame))
                self.track.add(frame, self.slam.odometry_poses[-1])
                if self._registrations() != registrations:  # its temporaries are free now: give their pages back
                    release_freed_memory()
                bar.update(task, completed=(frame.index - select.start) // select.stride + 1)
        self.skipped = len(self.notes)  # the scans skipped with a warning each
        if len(self.track.indices) < 2:
            raise BadInput(f"{self.options.input}: {len(self.track.indices)} readable scan(s); SLAM needs at least two")
        loop = time.perf_counter() - t_loop - self.timings.get("read", 0.0)
        odometry, register = self.odometry_run.seconds, self.register.seconds
        self.timings["odometry"] = odometry
        self.timings["closure registration"] = register
        self.timings["closure refinement + pose graph"] = max(loop - odometry - register, 0.0)

    def _registrations(self) -> tuple[int, int]:
        """How many closure registrations and odometry re-registrations (steps the check flagged) have run."""
        return self.register.computed, len(self.odometry_run.suspects)

    def _odometry(self, first_scan: np.ndarray) -> None:
        """The odometry: its settings (``self.config.odometry`` resolved on the first scan, and the KISS-ICP config
        built from them) resolved once, written into ``OUT/settings.json`` and keying its cache."""
        self.odometry_run, self.kiss_config = self.odometry(
            self.recording, self.select, "odometry.txt", first_scan, self.config.model_dump(mode="json")
        )
        self.write_settings(
            slam=self.config.model_dump(mode="json"),
            odometry=self.kiss_config.model_dump(mode="json"),
            kiss_icp=self.kiss_config.kiss_config().model_dump(mode="json"),
        )

    def _build_map(self) -> None:
        from .mapping import MapBuilder

        t0 = time.perf_counter()
        release_freed_memory()  # the loop's last temporaries, before the map's
        self.poses = self.slam.poses
        voxel = self.options.map_voxel or self.slam.scale.voxel_size / 4
        self.builder = MapBuilder(voxel, self.options.map_points)
        keyframes = self.slam.keyframes  # the map is their last reader: each scan is let go once it is in the map
        self.keyframe_count = len(keyframes)
        with self.progress() as bar:
            task = bar.add_task("map", total=self.keyframe_count)
            for k in list(keyframes):
                self.builder.add(keyframes.pop(k), self.poses[k])
                bar.advance(task)
        self.map_points = self.builder.points()
        self.timings["map"] = time.perf_counter() - t0

    def _write_results(self) -> None:
        from bufferx_o3d.io import write_point_cloud

        from .map_view import Line, render_top_view

        t0 = time.perf_counter()
        results, slam, track, poses = self.results, self.slam, self.track, self.poses
        write_pose_files(results, "odometry", track, slam.odometry_poses)
        write_pose_files(results, "poses", track, poses)
        write_frames(results, "frames.txt", track)
        write_closures(results, slam.closures, track)
        write_graph(results, slam.graph)
        write_point_cloud(results.path("map.ply"), self.map_points, float32=True)
        self.accepted = [c for c in slam.closures if c.accepted]
        self.truth = self._ground_truth()
        lines = []
        if self.truth is not None:
            T0 = np.linalg.inv(self.truth[0])
            lines.append(Line("ground truth", np.array([(T0 @ T)[:3, 3] for T in self.truth]), "#444444", ":", 1.2))
        lines += [
            Line("odometry (before closures)", np.array([T[:3, 3] for T in slam.odometry_poses]), "#ff7f0e", "--"),
            Line("after loop closures", np.array([T[:3, 3] for T in poses]), "#1f77b4"),
        ]
        render_top_view(
            results.path("map.png"),
            self.map_points,
            lines,
            [(poses[c.i][:3, 3], poses[c.j][:3, 3]) for c in self.accepted],
            f"accepted loop closures ({len(self.accepted)})",
            title=f"bufferx slam: {self.options.input.name}, {len(poses)} scans, {len(self.accepted)} loop closures",
        )
        self.timings["outputs"] = time.perf_counter() - t0

    def _ground_truth(self) -> Optional[list[np.ndarray]]:
        """Ground-truth ``T_world_sensor`` of each kept scan: from ``--gt`` or the recording's own."""
        return ground_truth(self.recording, self.track, self.options.gt, self.truth_file)

    def _run_evaluation(self) -> None:
        from bufferx_o3d.metrics import absolute_trajectory_error

        self.errors: list[str] = []
        if self.truth is not None:
            before = absolute_trajectory_error(self.slam.odometry_poses, self.truth)
            after = absolute_trajectory_error(self.poses, self.truth)
            self.errors.append(f"ATE against ground truth (after a rigid alignment): odometry {before:.3f} m, "
                               f"with loop closures {after:.3f} m")  # fmt: skip

    def _write_summary(self) -> None:
        o, slam, odometry, register = self.options, self.slam, self.odometry_run, self.register
        summary = [
            f"bufferx slam {o.input}",
            f"input: {self.recording.describe()}; used {len(self.poses)} scans ({self.select.describe()})"
            + (f", skipped {self.skipped}" if self.skipped else "")
            + ("" if self.track.timed else "; no timestamps: TUM files give the scan index as the time"),
            f"loop closures: {len(slam.closures)} proposed, {len(self.accepted)} accepted, "
            f"{len(slam.closures) - len(self.accepted)} rejected" + rejection_reasons(slam.closures),
        ]
        summary += self.errors
        summary += odometry_summary(odometry.live)
        summary += [
            f"map: {len(self.map_points)} points, voxel {self.builder.voxel_size:.3f} m, "
            f"from {self.keyframe_count} keyframes",
            f"cache: odometry of {odometry.replayed} scans and {register.reused} registrations reused"
            if odometry.replayed or register.reused
            else f"cache: {self.cache}",
        ]
        self.summary = self.results.finish(summary, self.notes, self.timings, self.t_start)


def rejection_reasons(closures: list) -> str:
    """`` (reason: count, ...)`` of the rejected closures."""
    counts: dict[str, int] = {}
    for c in closures:
        if not c.accepted:
            why = c.reason.split(":")[0].split(" < ")[0]
            why = "fitness too low" if why.startswith("fitness") else why
            why = "too few correspondences" if why.endswith("correspondences") else why
            counts[why] = counts.get(why, 0) + 1
    return f" ({', '.join(f'{k}: {v}' for k, v in counts.items())})" if counts else ""
