"""What a long run keeps on disk so that, stopped, it starts again where it was: odometry poses and global
registrations.

:class:`OdometryCache` appends each scan's odometry pose to a text file as soon as it is computed;
:class:`ReplayOdometry` gives the cached poses back for the scans that have one and runs the odometry from the last
of them on (a fresh odometry from its factory, its local map rebuilt from that scan). :class:`CachedRegistration`
wraps the global registration and keeps each result in a file named by the two scans' bytes and the registration's
settings. Both caches belong to one input and one set of settings (``key``: the commands put the package version,
the resolved settings, the precision and the weights' digest in it): a cache made for other ones is started afresh.
A cached odometry row is replayed only whole: the scan index, 12 finite numbers, what the odometry's step check
said of the step (0 quiet, 1 flagged and re-registered, 2 flagged and kept), and its newline.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import open3d as o3d

from bufferx_o3d.transforms import as_transform, inverse, motion_power

from .global_registration import GlobalRegistration
from .odometry import SweepClock, SweepShareEstimate, deskew_points

QUIET, RESCUED, KEPT = 0, 1, 2
"""what an odometry row's flag says of its step: the check passed it; flagged and re-registered; flagged and
kept as ICP had it"""


def digest(*parts: bytes) -> str:
    """A short hex digest of some bytes (cache file names)."""
    h = hashlib.sha1()
    for part in parts:
        h.update(part)
    return h.hexdigest()[:20]


class OdometryCache:
    """Odometry rows ``(scan index, pose)`` of one input, appended to ``path`` one line at a time, with
    :attr:`flagged` (what the odometry's step check said of each row's step: :data:`QUIET`, :data:`RESCUED` or
    :data:`KEPT`, so that a resumed run knows the steps it did not trust); the file's first line holds ``key``
    (JSON). An existing file with the same key is read
    back up to its first row that is not whole (a last line cut short by an interruption has no newline; a damaged
    one not an index, 12 finite numbers and a flag 0, 1 or 2); any other is replaced."""

    def __init__(self, path: Path, key: dict, resume: bool = True) -> None:
        self.path = Path(path)
        self.key = json.dumps(key, sort_keys=True)
        self.rows: list[tuple[int, np.ndarray]] = []
        self.flagged: list[int] = []
        if resume and self.path.is_file():
            lines = self.path.read_text().split("\n")[:-1]  # the part after the last newline is no whole row
            if lines and lines[0] == "# " + self.key:
                for line in lines[1:]:
                    row = self._parse(line)
                    if row is None:
                        break  # damaged: this row and what follows are computed again
                    self.rows.append(row[:2])
                    self.flagged.append(row[2])
        self.resumed = len(self.rows)
        self._rewrite()

    @staticmethod
    def _parse(line: str) -> Optional[tuple[int, np.ndarray, bool]]:
        """``(index, pose, flag)`` of a whole row (an integer, 12 finite numbers and 0, 1 or 2), else ``None``."""
        vals = line.split()
        if len(vals) != 14 or not vals[0].isdigit() or vals[13] not in ("0", "1", "2"):
            return None
        try:
            numbers = np.array([float(v) for v in vals[1:13]])
        except ValueError:
            return None
        if not np.isfinite(numbers).all():
            return None
        T = np.eye(4)
        T[:3] = numbers.reshape(3, 4)
        return int(vals[0]), T, int(vals[13])

    def _rewrite(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        rows = [self._line(i, T, f) for (i, T), f in zip(self.rows, self.flagged)]
        tmp.write_text("".join([f"# {self.key}\n"] + rows))
        os.replace(tmp, self.path)

    @staticmethod
    def _line(index: int, T: np.ndarray, flagged: int) -> str:
        return f"{index} " + " ".join(f"{v:.12e}" for v in np.asarray(T)[:3].ravel()) + f" {int(flagged)}\n"

    def truncate(self, n: int) -> None:
        """Keep only the first ``n`` rows (the input changed after them)."""
        self.rows, self.flagged = self.rows[:n], self.flagged[:n]
        self._rewrite()

    def append(self, index: int, T: np.ndarray, flagged: int = 0) -> None:
        self.rows.append((int(index), np.asarray(T, dtype=np.float64)))
        self.flagged.append(int(flagged))
        with self.path.open("a") as f:
            f.write(self._line(index, T, flagged))


class ReplayOdometry:
    """Odometry with a cache: :meth:`register` (the interface of :class:`bufferx_o3d.pipelines.odometry.KissOdometry`)
    returns the cached pose of each scan that has one and registers the others with an odometry that
    ``make_odometry()`` builds (anything with ``register(scan) -> T_world_sensor``; its settings fixed beforehand, e.g.
    a KISS-ICP config derived once from the recording's first scan and part of the cache's key, never from a later
    scan), appending their poses to the cache. Call :meth:`next_frame` with each scan's index before registering it,
    so that a cache whose scans differ from the input is not replayed. :attr:`deskewed_scan`: the last scan deskewed
    by the motion of its step where it has per-point times (``deskew``: the odometry's setting), else ``None``: the
    keyframe the loop closures and the map use."""

    def __init__(
        self, cache: OdometryCache, make_odometry: Callable[[], Any], deskew: bool = True, estimate: bool = True
    ) -> None:
        self.cache = cache
        self._make = make_odometry
        self.deskew = deskew
        self._clock = SweepClock()
        self._sweep: Optional[tuple] = None  # the last scan, its times and its sweep's motion, where deskewed
        self._kiss: Optional[Any] = None
        self._anchor = np.eye(4)
        self._k = 0
        self._index: Optional[int] = None
        self._last: Optional[tuple] = None  # previous (scan, its point times, pose)
        self.estimate = estimate
        self._estimate = SweepShareEstimate()
        self._live_curve: Any = "compute"  # the sweep-share curve the live odometry made of the last step (or None)
        self.replayed = 0
        self.seconds = 0.0
        self._suspects: list[int] = []
        self._unrepaired: list[int] = []

    def next_frame(self, index: int) -> None:
        self._index = int(index)

    def register(
        self, scan: np.ndarray, times: Optional[np.ndarray] = None, stamp: Optional[float] = None
    ) -> np.ndarray:
        if self._index is None:
            raise RuntimeError("ReplayOdometry.register: call next_frame(index) first")
        t0 = time.perf_counter()
        rows = self.cache.rows
        if self._kiss is None and self._k < len(rows) and rows[self._k][0] == self._index:
            T = rows[self._k][1]
            flagged = self.cache.flagged[self._k]
            self.replayed += 1
        else:
            if self._k < len(rows):
                self.cache.truncate(self._k)
            T, flagged = self._live(scan, times, stamp)
            self.cache.append(self._index, T, flagged)
        if flagged:
            self._suspects.append(self._k)
        if flagged == KEPT:
            self._unrepaired.append(self._k)
        self._sweep = self._sweep_of(scan, times, stamp, T)
        self._k += 1
        self._index = None
        self._last = (scan, times, T)
        self.seconds += time.perf_counter() - t0
        return as_transform(T, name="odometry pose")

    def _sweep_of(
        self, scan: np.ndarray, times: Optional[np.ndarray], stamp: Optional[float], T: np.ndarray
    ) -> Optional[tuple]:
        """What :attr:`deskewed_scan` deskews ``scan`` by: the share of its step (from the pose before to ``T``,
        replayed or live) that its sweep spans; ``None`` where it is not deskewed."""
        share = self._clock.share(scan, times, stamp)
        if self.deskew and share is None and self._clock.timed and self._last is not None and self.estimate:
            # the recording does not say how far apart its scans are: the live odometry's estimate, found again
            # from the same scans and poses
            # a live odometry that has seen every scan made this step's curve already: the same scans, the same step
            curve = self._live_curve if self.replayed == 0 and self._kiss is not None else "compute"
            self._estimate.add(*self._last[:2], scan, times, inverse(self._last[2]) @ T, index=self._k, curve=curve)
            share = self._estimate.share or None
            if share is not None:  # this scan's keyframe is deskewed by it already
                self._estimate.discard(self._k)
        if not self.deskew or share is None or self._last is None:
            return None
        return scan, times, motion_power(inverse(self._last[2]) @ T, share)

    def redeskew(self, keyframes: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """The keyframes (index -> points, counted from the first scan registered here) of the scans not deskewed
        before the sweep share was estimated, deskewed by it, each once; nothing before
        (:meth:`.odometry.SweepShareEstimate.deskew_pending`)."""
        return self._estimate.deskew_pending(keyframes)

    @property
    def redeskew_due(self) -> bool:
        """Whether :meth:`redeskew` has keyframes to deskew now (:attr:`.odometry.SweepShareEstimate.due`)."""
        return self._estimate.due

    @property
    def deskewed_scan(self) -> Optional[np.ndarray]:
        """The last scan deskewed as the odometry's last pass deskews it (:func:`.odometry.deskew_points`), computed
        when asked for (a keyframe's, not every scan's); the same for a replayed scan as for a live one, so a resumed
        run's keyframes are a fresh run's. ``None`` where it is not deskewed."""
        return None if self._sweep is None else deskew_points(*self._sweep)

    @property
    def live(self) -> Optional[Any]:
        """The odometry that registers the scans no cache row holds (``None`` while every pose was replayed)."""
        return self._kiss

    @property
    def suspects(self) -> list[int]:
        """The scans (counted from the first registered here) whose step the odometry's own check flagged
        (:attr:`.odometry.KissOdometry.suspects`), replayed ones included: the cache keeps the flag."""
        return list(self._suspects)

    @property
    def unrepaired(self) -> list[int]:
        """The flagged scans whose pose stayed ICP's (:attr:`.odometry.KissOdometry.unrepaired`), replayed ones
        included."""
        return list(self._unrepaired)

    def _live(
        self, scan: np.ndarray, times: Optional[np.ndarray], stamp: Optional[float] = None
    ) -> tuple[np.ndarray, int]:
        """The live odometry's pose of ``scan`` and what its step check said of the step."""
        if self._kiss is None:
            self._kiss = self._make()
            if self._last is not None:  # after replayed poses: the odometry's map rebuilt from the last of them
                last_scan, _, self._anchor = self._last
                self._kiss.register(last_scan)
        names = ("suspects", "rescued", "turned")  # flagged; repaired by BUFFER-X or by the turn search
        before = [len(getattr(self._kiss, name, ())) for name in names]
        estimate = getattr(self._kiss, "sweep_estimate", None)
        curves = len(estimate.curves) if estimate is not None else 0
        live = self._kiss.register(scan, **timing(times, stamp))
        if estimate is None or not getattr(self._kiss.settings, "estimate_sweep_share", False):
            self._live_curve = "compute"  # an odometry that estimates nothing: the replay computes the curve itself
        else:
            self._live_curve = estimate.curves[curves] if len(estimate.curves) > curves else None
        flagged, rescued, turned = (len(getattr(self._kiss, name, ())) > n for name, n in zip(names, before))
        return self._anchor @ live, (RESCUED if rescued or turned else KEPT) if flagged else QUIET


def timing(times: Optional[np.ndarray], stamp: Optional[float]) -> dict:
    """The keyword arguments of an odometry's ``register(scan, ...)`` for a scan's per-point ``times`` and its
    ``stamp``, only those known: an odometry that takes neither (``register(scan)``) is called as before."""
    return {k: v for k, v in (("times", times), ("stamp", stamp)) if v is not None}


class CachedRegistration:
    """A global registration whose results are kept in ``folder``, one ``.npz`` per pair of scans, keyed by the
    two scans' bytes and ``key`` (the registration's settings: :func:`.global_registration.registration_settings`)."""

    def __init__(self, register: GlobalRegistration, folder: Optional[Path], key: str) -> None:
        self.register = register
        self.folder = Path(folder) if folder is not None else None
        self.key = key.encode()
        self.computed = 0
        self.reused = 0
        self.seconds = 0.0

    def __call__(self, source: np.ndarray, target: np.ndarray) -> o3d.pipelines.registration.RegistrationResult:
        path = None
        if self.folder is not None:
            src, tgt = (np.ascontiguousarray(np.asarray(x, dtype=np.float64)) for x in (source, target))
            path = self.folder / f"{digest(self.key, src.tobytes(), tgt.tobytes())}.npz"
            if path.is_file():
                self.reused += 1
                return _load_result(path)
        t0 = time.perf_counter()
        result = self.register(source, target)
        self.seconds += time.perf_counter() - t0
        self.computed += 1
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.stem + ".tmp.npz")
            np.savez(
                tmp,
                transformation=np.asarray(result.transformation),
                fitness=result.fitness,
                inlier_rmse=result.inlier_rmse,
                correspondences=np.asarray(result.correspondence_set, dtype=np.int64).reshape(-1, 2),
            )
            os.replace(tmp, path)
        return result


def _load_result(path: Path) -> o3d.pipelines.registration.RegistrationResult:
    with np.load(path) as f:
        result = o3d.pipelines.registration.RegistrationResult()
        result.transformation = f["transformation"]
        result.fitness = float(f["fitness"])
        result.inlier_rmse = float(f["inlier_rmse"])
        result.correspondence_set = o3d.utility.Vector2iVector(f["correspondences"].astype(np.int32))
    return result
