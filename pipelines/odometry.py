"""LiDAR odometry with a safety net: KISS-ICP's frame-to-map steps, each checked, a failed one re-registered by
BUFFER-X.

:class:`KissOdometry` runs KISS-ICP's own parts (``kiss_icp``: preprocessing and deskewing, voxelization, adaptive
threshold, point-to-map ICP, voxel-hash local map) one step at a time, as ``kiss_icp.kiss_icp.KissICP`` does, with
one step added between the ICP and the map update: the **step check**. A step whose scan, placed where ICP put it,
overlaps the local map far less than the recent steps did (:func:`map_fit`: the share of the scan's points that
fall in voxels of the map) is suspect: on a fast turn the constant-velocity prediction is tens of degrees off and
ICP settles in a wrong minimum, and once such a scan is in the map every later step is off too. A suspect step is
first searched for by ICP from the prediction turned by +-20, 40, 60 degrees about the walk's turn axis (the **turn
search**: a few iterations from each start on a subset of the points, the best start by map fit, then ICP on all
points); where that fits the map no better, it is re-registered onto the previous scan by global registration
(BUFFER-X's fast preset: no initial guess needed), that pose is polished by the same point-to-map ICP, and whichever
pose fits the map better is kept; the constant-velocity prediction is reseeded from it. Three more signs make a step suspect: ICP moved it many voxels from
the prediction (a slide along a corridor, which fits the map as well as the truth), the step is far longer than
the recent trusted steps (a jump: once a wrong step is in, the constant-velocity prediction repeats it, and ICP
settles beside the repeat, fitting a map those scans have just filled), or, with the **free-space test** on
(``max_free_space_violation``, off by default), the pose puts the scan where the previous scan's sensor saw
through, or the other way round (:mod:`.free_space`: a scan laid onto walls seen before fits the map as well as the
truth, but crosses space the previous scan saw empty). On a quiet step the check costs one voxel look-up of the
scan (and with the free-space test a range image of it and two look-ups, 3-10 ms).
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterable, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.io import as_points
from bufferx_o3d.optional import require
from bufferx_o3d.sampling import voxel_down
from bufferx_o3d.transforms import (
    as_transform,
    inverse,
    make_transform,
    motion_power,
    motion_twist,
    move_by_powers,
    rotation_about,
    rotation_angle,
)
from bufferx_o3d.validation import MIN_POINTS

from .free_space import BIN_DEG, RangeImage, ScanPair

KISS_MAX_RANGE = 100.0
MEDIAN_RANGE_VOXELS = 10.0
"""the default voxel is at least the first scan's median range over this"""
MAX_VOXEL = 1.0
"""the default voxel is at most this (KISS-ICP's voxel at its 100 m range), metres"""
KISS_SOURCE_POINTS = 2500
"""about the registration points a scan has at KISS-ICP's design point: its defaults (a 1 m voxel at 100 m range)
leave 2,359 of the shared real KITTI scan's 124k points (a 64-beam sensor outdoors)"""
KISS_MAP_SPACING = 1.0 / np.sqrt(20.0)
"""metres: how far apart KISS-ICP's map keeps its points at its design point (voxel / sqrt(max_points_per_voxel):
a 1 m voxel holding at most 20 points)"""
MIN_POINTS_PER_VOXEL = 5
"""the default map density's floor, points a voxel"""
MIN_TRUSTED_STEPS = 3
"""the jump test waits for this many trusted steps to measure the recent motion by"""
TURN_AXIS_MIN_DEG = 5.0
"""trusted steps turning more than this many degrees teach the turn search its axis (:attr:`KissOdometry.turn_axis`)"""
FREE_SPACE_POINTS = 20_000
"""the free-space test measures its shares on at most this many points of each scan (every k-th; the range images
keep every point): 2 ms instead of 20 ms a pose for two OS0-128 scans of 123k points, the same share to 0.05 %"""
DESKEW_RULE = "sweep share"
"""how scans are deskewed (:meth:`KissOdometry._deskewing`), part of the odometry cache's key: a cache made under
another rule is not replayed"""
SWEEP_SECONDS = (0.005, 1.0)
"""a LiDAR sweep lasts between these many seconds: per-point times are read in the one unit (s, ms, us, ns) that
puts their span there (the ranges do not overlap)"""


class OdometryConfig(BaseModel):
    """The odometry's settings: KISS-ICP's (``max_range``, ``min_range``, ``voxel_size``, ``deskew``) and the step
    check's. Unset KISS-ICP values are derived from the first scan (:meth:`resolve`)."""

    model_config = ConfigDict(extra="forbid")

    max_range: Optional[float] = Field(
        None,
        gt=0,
        description="metres; returns farther than this are dropped; default: KISS-ICP's 100 m. Not the first "
        "scan's farthest return: a drive that starts in a garage (10 m) would drop everything beyond 10 m for the "
        "rest of the recording",
    )
    min_range: float = Field(0.0, ge=0, description="metres; returns closer than this are dropped (KISS-ICP's 0)")
    voxel_size: Optional[float] = Field(
        None,
        gt=0,
        description="metres; default: KISS-ICP's max_range / 100 rule on the first scan's reach (its farthest return "
        "within max_range), but at least a tenth of the first scan's median "
        "range and at most 1 m (indoors, where the farthest return is 20 m and the median 6 m, 0.6 m rather "
        "than 0.2 m: ICP's cost falls with the voxel's square, and the step check tells failed steps from right "
        "ones as well there), coarser where the first scan would keep more than max_source_points registration "
        "points",
    )
    deskew: bool = Field(
        True, description="motion-compensate each scan with its per-point times, where the recording has them"
    )
    deskew_passes: int = Field(
        2,
        ge=1,
        description="deskewing passes of a scan with per-point times: the first by the predicted motion (KISS-ICP's "
        "one pass), each further one by the motion the step found, with ICP from there (chosen on tuning seed 0 with "
        "bent scans: the VLP-16 and OS1-64 walks' odometry 0.092 -> 0.023 m and 0.135 -> 0.023 m, the lap "
        "0.401 -> 0.265 m)",
    )
    scan_period: Optional[float] = Field(
        None,
        gt=0,
        description="seconds from one scan of the recording to the next, for a recording without timestamps (a "
        "folder of full0.pcd, full1.pcd ...): deskewing needs the share of the motion between two scans that a "
        "sweep spans. Unset, such scans are deskewed by the share estimated from them (estimate_sweep_share) once it "
        "is known, and not before; the recording's own timestamps are used where it has them",
    )
    estimate_sweep_share: bool = Field(
        True,
        description="where the scans carry per-point times but nothing says how far apart the scans are (no "
        "timestamps, times relative to the sweep, no scan_period), estimate the share of the motion between two "
        "scans that a sweep spans from the scans themselves (odometry.sweep_share_curve: over the first turning "
        "steps, the share whose deskewing makes consecutive scans keep each other's free space best) and deskew "
        "with it from then on",
    )
    max_source_points: int = Field(
        KISS_SOURCE_POINTS,
        ge=100,
        description="the default voxel is coarsened until the first scan has at most this many registration points "
        "(KISS-ICP's source: the scan voxelized at 1.5 voxels), KISS-ICP's design point: a dense sensor indoors "
        "(a 128-beam scan at a 0.29 m voxel has 3,500) pays for ICP like a 64-beam scan outdoors, not 2-3x more",
    )
    max_points_per_voxel: Optional[int] = Field(
        None,
        ge=1,
        description="KISS-ICP's local map density; default: as many points a voxel as keep KISS-ICP's own map "
        "spacing (voxel / sqrt(points), 0.22 m at its 1 m voxel and 20 points), at least 5 and at most 20: 20 at a "
        "1 m voxel, 7 at 0.6 m, 5 at 0.5 m and finer. Every ICP iteration pairs each registration point with up "
        "to 27 voxels of points, so a map as dense at a 0.32 m voxel as KISS-ICP's at 1 m costs 4x the time for "
        "the same precision (chosen on tuning seeds 0 and 1 of the simulated handheld walks and the kitti-like lap: "
        "ICP time 43 -> 20 s on the OS0-128 walk, ATE within 5 mm on every walk; 5 points at the lap's 1 m voxel "
        "doubled its drift)",
    )
    max_iterations: int = Field(500, ge=1, description="KISS-ICP's ICP iterations at most per scan")
    coarse_points: int = Field(
        600,
        ge=0,
        description="ICP runs first on about this many of the registration points (every k-th), then on all of "
        "them from there: where the prediction is far off (fast turns at 2 Hz) most iterations are spent getting "
        "near, and those cost a fraction on a subset; 0: one ICP on all points, as KISS-ICP",
    )
    safety_net: bool = Field(True, description="check every step and re-register a suspect one by BUFFER-X")
    suspect_fit_ratio: float = Field(
        0.8,
        gt=0,
        le=1,
        description="a step is suspect when its map fit falls below this share of the median fit of the recent "
        "steps (chosen on the tuning seed 0 of the simulated handheld recording, VLP-16 and OS0-128 at voxels of "
        "0.3-0.6 m: failed steps fit 0.30-0.68 of the median, right ones at least 0.99)",
    )
    recent_steps: int = Field(10, ge=1, description="the steps whose median map fit a new step is compared with")
    suspect_deviation_voxels: float = Field(
        5.0,
        gt=0,
        description="a step is suspect too when ICP moved it this many voxels away from the constant-velocity "
        "prediction (a slide along a corridor fits the map as well as the truth; chosen on the tuning seed 0: "
        "right steps of the handheld recording deviate at most 3.2 voxels, slides 4-27)",
    )
    suspect_step_factor: float = Field(
        2.0,
        ge=0,
        description="a step is suspect too when its translation exceeds this many times the median translation of "
        "the recent trusted steps, plus suspect_step_voxels voxels (0: no such test). A walker or a car cannot "
        "double its speed between two scans; a failed step that the constant-velocity prediction then repeats "
        "can (the Livox Avia walks of tuning seeds 0 and 1 locked into 6 m, 50 deg steps for 60 scans, each "
        "fitting the map its predecessors had just filled; with the test their odometry's ATE went 7.37 -> 6.08 m "
        "and 9.65 -> 6.85 m, and the VLP-16, OS1-64, OS0-128 walks and the kitti-like lap flagged no more steps)",
    )
    suspect_step_voxels: float = Field(
        2.0, ge=0, description="the jump test's allowance beyond suspect_step_factor x the recent median, in voxels"
    )
    max_free_space_violation: Optional[float] = Field(
        None,
        ge=0,
        le=1,
        description="the free-space test, off by default (None); on (free_space.MAX_VIOLATION, 0.015, the loop "
        "closures' threshold) a step is suspect too when its pose puts more than this share of the scan, or of the "
        "previous scan, in space the other scan's sensor saw through (free_space.ScanPair: a wrong step that fits "
        "the map as well as the truth, laying the scan onto walls seen before, crosses the space the previous scan "
        "saw empty; the turn search then prefers the starts that pass it). Tuning seed 0: on the Livox Avia walk "
        "it flags 70 of the 80 KISS-ICP steps more than 0.3 m or 3 deg off and none of the 39 right ones; on the "
        "kitti-like lap 5 steps 0.9-3.5 deg off that nothing else flags, whose re-registration takes the lap's "
        "odometry from 1.39 to 0.10 m. Its verdict is taken at the pose the deskewing passes end at, so a scan "
        "with per-point times bent by a turning sweep passes (swept walks of tuning seeds 0-2: 0-1 right steps not "
        "trusted). Off by default because a bent scan without per-point times is never deskewed: on those walks it "
        "marks 5-14 right steps not trusted",
    )
    turn_search_deg: float = Field(
        60.0,
        ge=0,
        le=180,
        description="a suspect step is first searched for by ICP from the prediction turned about the walk's turn "
        "axis (KissOdometry.turn_axis: learnt from the trusted turns, the sensor's z axis until then) by up to this "
        "many degrees either way, before BUFFER-X; 0: BUFFER-X only. On a "
        "fast turn at 2 Hz the prediction is tens of degrees off in yaw and ICP settles in a wrong minimum; "
        "started near the truth it converges (chosen on tuning seed 0 of the simulated handheld walks: the search "
        "repaired 9 of 10, 9 of 10 and 10 of 11 flagged steps of the VLP-16, OS1-64 and OS0-128 walks, with the "
        "same ATE, in about a fifth of BUFFER-X's time)",
    )
    turn_search_step_deg: float = Field(
        20.0, gt=0, description="degrees between the turn search's starts (60 and 20: six starts, +-20, 40, 60)"
    )
    turn_search_iterations: int = Field(
        15,
        ge=1,
        description="ICP iterations at most from each start of the turn search, on the coarse subset of the "
        "registration points (coarse_points); the best start by map fit then gets ICP on all points",
    )
    rescue_preset: str = Field("fast", description="BUFFER-X preset that re-registers a suspect step")
    rescue_max_points: int = Field(
        2_000_000,
        ge=100,
        description="the re-registration subsamples larger scans to this many points first (BufferXConfig.max_points; "
        "every point of a scan by default). Not the loop closures' 40,000 (global_registration.SCAN_MAX_POINTS): on "
        "the OS0-128 walks of tuning seeds 0 and 1 (125k points a scan) 40,000 points made the odometry's ATE "
        "0.016 -> 0.037 m and 0.012 -> 0.072 m, where every point kept 0.016 and 0.012 m",
    )
    threads: int = Field(0, ge=0, description="KISS-ICP's registration threads (0: all cores, KISS-ICP's default)")

    def resolve(self, first_scan: Any) -> "OdometryConfig":
        """A copy with ``max_range`` and ``voxel_size`` set: given values kept, ``max_range`` else KISS-ICP's 100 m,
        the voxel else derived from ``first_scan`` (:attr:`voxel_size`'s rule on its reach: its farthest return
        within ``max_range``)."""
        max_range = self.max_range if self.max_range is not None else KISS_MAX_RANGE
        voxel = self.voxel_size
        if voxel is None:
            pts = as_points(first_scan, name="first scan", min_points=MIN_POINTS)
            ranges = np.linalg.norm(pts, axis=1)
            pts, ranges = pts[ranges <= max_range], ranges[ranges <= max_range]
            reach = float(ranges.max()) if len(ranges) else 0.0
            if reach <= 0:
                raise ValueError(f"first scan: no point between the sensor origin and max_range ({max_range:g} m)")
            voxel = min(max(reach / 100.0, float(np.median(ranges)) / MEDIAN_RANGE_VOXELS), MAX_VOXEL)
            voxel = budget_voxel(pts, voxel, self.max_source_points)
        density = self.max_points_per_voxel or map_points_per_voxel(voxel)
        return self.model_copy(update={"max_range": max_range, "voxel_size": voxel, "max_points_per_voxel": density})

    def kiss_config(self) -> Any:
        """KISS-ICP's ``KISSConfig`` for these (resolved) settings."""
        if self.max_range is None or self.voxel_size is None or self.max_points_per_voxel is None:
            raise ValueError("OdometryConfig.kiss_config: resolve() the settings on the first scan first")
        KISSConfig = require("kiss_icp.config", "KISS-ICP odometry").KISSConfig
        config = KISSConfig()
        config.data.max_range = self.max_range
        config.data.min_range = self.min_range
        config.data.deskew = self.deskew
        config.mapping.voxel_size = self.voxel_size
        config.mapping.max_points_per_voxel = self.max_points_per_voxel
        config.registration.max_num_threads = self.threads
        config.registration.max_num_iterations = self.max_iterations
        return config


def map_points_per_voxel(voxel_size: float) -> int:
    """The default map density at ``voxel_size``: the points a voxel that keep KISS-ICP's map spacing
    (:data:`KISS_MAP_SPACING`), between :data:`MIN_POINTS_PER_VOXEL` and KISS-ICP's 20."""
    return int(min(20, max(MIN_POINTS_PER_VOXEL, round((voxel_size / KISS_MAP_SPACING) ** 2))))


def sweep_seconds(times: np.ndarray) -> Optional[float]:
    """How long the sweep of a scan's per-point ``times`` lasted, in seconds: their span in the one unit (s, ms, us,
    ns) that makes it a sweep's length (:data:`SWEEP_SECONDS`); ``None`` where no unit does."""
    span = float(np.ptp(times)) if len(times) else 0.0
    for unit in (1.0, 1e-3, 1e-6, 1e-9):
        if SWEEP_SECONDS[0] <= span * unit <= SWEEP_SECONDS[1]:
            return span * unit
    return None


def source_points(points: np.ndarray, voxel_size: float) -> int:
    """How many registration points KISS-ICP keeps of a scan at ``voxel_size``: its source, the scan voxelized at
    half a voxel and then at 1.5 voxels (Open3D's voxel grid here; KISS-ICP's own differs by its grid origin)."""
    return len(voxel_down(voxel_down(points, 0.5 * voxel_size, voxel_order=True), 1.5 * voxel_size, voxel_order=True))


def budget_voxel(points: np.ndarray, voxel_size: float, budget: int) -> float:
    """``voxel_size``, coarsened (by at least 5% a step, at most to :data:`MAX_VOXEL`) until ``points`` (a scan)
    have at most ``budget`` registration points (:func:`source_points`); ``voxel_size`` where they already do."""
    if len(points) == 0:
        return voxel_size
    count = source_points(points, voxel_size)
    while count > budget and voxel_size < MAX_VOXEL:
        # the count falls about as the voxel's square (a surface), so one step lands near the budget
        voxel_size = min(voxel_size * max(1.05, float(np.sqrt(count / budget))), MAX_VOXEL)
        count = source_points(points, voxel_size)
    return voxel_size


def default_kiss_config(first_scan: Any, num_threads: int = 0):
    """KISS-ICP's ``KISSConfig`` with :class:`OdometryConfig`'s defaults resolved on ``first_scan``."""
    return OdometryConfig(threads=num_threads).resolve(first_scan).kiss_config()


def _voxel_keys(points: np.ndarray, size: float) -> np.ndarray:
    """One int64 per point naming its voxel of edge ``size`` (21 bits an axis: +-1e6 voxels)."""
    q = np.floor(points / size).astype(np.int64) + (1 << 20)
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


def map_fit(points: np.ndarray, T_world_sensor: np.ndarray, map_points: np.ndarray, voxel_size: float) -> float:
    """Share of ``points`` (sensor frame) that, placed at ``T_world_sensor``, fall in a voxel holding map points."""
    return _fit(points, T_world_sensor, np.unique(_voxel_keys(map_points, voxel_size)), voxel_size)


def _fit(points: np.ndarray, T_world_sensor: np.ndarray, occupied: np.ndarray, voxel_size: float) -> float:
    """:func:`map_fit` against the map's ``occupied`` voxel keys (sorted, unique)."""
    if len(points) == 0 or len(occupied) == 0:
        return 0.0
    keys = _voxel_keys(points @ T_world_sensor[:3, :3].T + T_world_sensor[:3, 3], voxel_size)
    at = np.minimum(np.searchsorted(occupied, keys), len(occupied) - 1)
    return float((occupied[at] == keys).mean())


def normalized_times(times: np.ndarray) -> np.ndarray:
    """Per-point ``times`` as KISS-ICP deskews with them: 0 at the sweep's first point, 1 at its last."""
    t = np.asarray(times, dtype=np.float64).ravel()
    return (t - t.min()) / np.ptp(t)


class SweepClock:
    """The share of the motion between two scans that a scan's sweep spans, scan after scan: the sweep's length
    (:func:`sweep_seconds`) over the time since the scan before, from the scans' ``stamp``s or from per-point times
    that are absolute (``None`` where neither tells it, or the scan has no usable times)."""

    def __init__(self) -> None:
        self._stamp: Optional[float] = None
        self._start: Optional[float] = None
        self.timed = False
        """whether the last scan had per-point times spanning a sweep"""

    def share(self, pts: np.ndarray, times: Optional[np.ndarray], stamp: Optional[float]) -> Optional[float]:
        previous, self._stamp = self._stamp, stamp
        before, self._start, self.timed = self._start, None, False
        if times is None:
            return None
        t = np.asarray(times, dtype=np.float64).ravel()
        if len(t) != len(pts):
            raise ValueError(f"scan: {len(t)} point times for {len(pts)} points")
        if not np.isfinite(t).all():
            raise ValueError("scan: point times that are not finite")
        seconds = sweep_seconds(t)
        if seconds is None:
            return None
        self.timed = True
        self._start = float(t.min()) * seconds / float(np.ptp(t))
        if stamp is not None and previous is not None and stamp > previous:
            return min(seconds / (stamp - previous), 1.0)
        if before is not None and self._start - before > 0.5 * seconds:  # absolute point times
            return min(seconds / (self._start - before), 1.0)
        return None


def deskew_points(points: np.ndarray, times: np.ndarray, sweep_motion: np.ndarray) -> np.ndarray:
    """``points`` (a scan's, sensor frame at the sweep's end) with the sweep's motion taken out as KISS-ICP does:
    each point moved by ``sweep_motion`` to the power (its normalized time - 1)."""
    return move_by_powers(points, sweep_motion, normalized_times(times) - 1.0)


SHARE_CANDIDATES = (1.0, 1 / 2, 1 / 3, 1 / 4, 1 / 5, 1 / 6, 1 / 8, 1 / 10, 0.0)
"""the sweep shares :func:`sweep_share_curve` weighs: a sweep per scan, a 10 Hz sensor recorded at 5, 3.3, 2.5, 2,
1.7, 1.25, 1 Hz, and no motion within the sweep"""
SHARE_TURN_DEG = 10.0
"""a step weighs the sweep's share only where it turned more than this: a straight walk's sweep bends a scan too
little to tell the shares apart"""
SHARE_STEPS = 5
"""the estimate sums the curves of this many steps"""
SHARE_PENDING = 64
"""scans before the estimate whose times and steps are kept for deskewing their keyframes later"""
SHARE_MAX_VIOLATION = 0.01
"""a step's curve counts only where its best share leaves at most this much in free space (a step that is itself
wrong violates at every share) and its worst at least this much more (a share makes a difference)"""


def sweep_share_curve(
    previous: np.ndarray, previous_times: np.ndarray, scan: np.ndarray, times: np.ndarray, step: np.ndarray
) -> Optional[np.ndarray]:
    """For each of :data:`SHARE_CANDIDATES`, how much of two consecutive scans (both with per-point ``times``, as
    recorded: not deskewed) lies in the other's free space under the motion ``step`` between them, both deskewed
    by that share of ``step`` (constant velocity over two scans; :class:`.free_space.ScanPair`). A scan bent by its
    sweep's turn puts a slice of itself where its neighbour saw through; deskewed by too large a share it bends the
    other way. ``None`` where the step turned less than :data:`SHARE_TURN_DEG`, or the curve does not tell
    (:data:`SHARE_MAX_VIOLATION`)."""
    if rotation_angle(step[:3, :3]) < SHARE_TURN_DEG:
        return None
    curve = []
    for share in SHARE_CANDIDATES:
        motion = motion_power(step, share)
        a = deskew_points(previous, previous_times, motion) if share else previous
        b = deskew_points(scan, times, motion) if share else scan
        curve.append(ScanPair(a, b, max_points=FREE_SPACE_POINTS).violation(step).violation)
    curve = np.array(curve)
    if curve.min() > SHARE_MAX_VIOLATION or curve.max() - curve.min() < SHARE_MAX_VIOLATION:
        return None
    return curve


class SweepShareEstimate:
    """The sweep's share of the motion between scans, from the scans of a recording that does not say how far apart
    they are: :meth:`add` each step between two scans that were not deskewed; after :data:`SHARE_STEPS` steps whose
    :func:`sweep_share_curve` tells, :attr:`share` is the candidate with the least summed violation (``None``
    before). The same steps give the same estimate, so a run replayed from a cache finds it again. The scans added
    before it (``index``) keep their times and steps, at most :data:`SHARE_PENDING` of them, so that their keyframes
    can be deskewed once it is known (:meth:`deskew_pending`)."""

    def __init__(self) -> None:
        self.curves: list[np.ndarray] = []
        self.share: Optional[float] = None
        self._pending: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def add(
        self, previous: np.ndarray, previous_times: Optional[np.ndarray], scan: np.ndarray, times: np.ndarray,
        step: np.ndarray, index: Optional[int] = None, curve: Any = "compute",
    ) -> None:  # fmt: skip
        """Add the step between ``previous`` and ``scan`` (``curve``: its :func:`sweep_share_curve`, or ``None``,
        where an odometry that saw the same two scans and step made it already)."""
        if self.share is not None:
            return
        if previous_times is not None and len(previous_times) == len(previous):
            if isinstance(curve, str):
                curve = sweep_share_curve(previous, previous_times, scan, times, step)
            if curve is not None:
                self.curves.append(curve)
                if len(self.curves) >= SHARE_STEPS:
                    self.share = SHARE_CANDIDATES[int(np.argmin(np.sum(self.curves, axis=0)))]
        if index is not None and len(self._pending) < SHARE_PENDING:  # not deskewed: the share was not known yet
            self._pending[index] = (times, step)

    def discard(self, index: int) -> None:
        """Forget a scan added before the share was known that was deskewed after all (the one whose step made the
        estimate, where its keyframe is taken after it)."""
        self._pending.pop(index, None)

    @property
    def due(self) -> bool:
        """Whether :meth:`deskew_pending` has keyframes to deskew: the share is known (and not 0) and scans added
        before it wait."""
        return bool(self.share) and bool(self._pending)

    def deskew_pending(self, keyframes: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """Once :attr:`share` is known (and not 0): the ``keyframes`` (index -> points as recorded) of the scans
        added before it, deskewed by it (float32), each once; else nothing."""
        if not self.due:
            return {}
        out = {
            k: deskew_points(keyframes[k], times, motion_power(step, self.share)).astype(np.float32)
            for k, (times, step) in self._pending.items()
            if k in keyframes
        }
        self._pending.clear()
        return out


GlobalRegistration = Callable[[np.ndarray, np.ndarray], Any]


class KissOdometry:
    """Frame-to-map odometry: feed scans in order, get ``T_world_sensor`` with the first scan at the origin.

    ``config``: an :class:`OdometryConfig` (resolved on the first scan where values are unset), or a KISS-ICP
    ``KISSConfig`` (used as it is, with the step check's defaults). ``rescue``: the global registration
    ``(source, target) -> RegistrationResult`` that re-registers a suspect step (default: BUFFER-X with
    ``config.rescue_preset``, built when first needed). :attr:`rescued` lists the scans whose pose came from it,
    :attr:`suspects` every scan the check flagged, :attr:`fits` each step's map fit.
    """

    def __init__(self, config: Any = None, rescue: Optional[GlobalRegistration] = None) -> None:
        if config is None or isinstance(config, OdometryConfig):
            self.settings: OdometryConfig = config or OdometryConfig()
            self._kiss_config = None
        else:  # a KISSConfig
            self.settings = OdometryConfig(
                max_range=config.data.max_range,
                min_range=config.data.min_range,
                voxel_size=config.mapping.voxel_size,
                deskew=config.data.deskew,
                max_points_per_voxel=config.mapping.max_points_per_voxel,
            )
            self._kiss_config = config
        self._rescue = rescue
        self._parts: Optional[dict] = None
        self.last_pose = np.eye(4)
        self.last_delta = np.eye(4)
        self._previous: Optional[np.ndarray] = None
        self.fits: list[float] = []
        self.steps: list[float] = []
        """the translations of the trusted steps (quiet or re-registered), metres: the jump test's reference"""
        self.suspects: list[int] = []
        self.rescued: list[int] = []
        self.rescue_seconds = 0.0
        self.turned: list[int] = []
        """the flagged steps whose pose came from the turn search (:meth:`_turned_pose`)"""
        self.turn_seconds = 0.0
        self._turns = np.zeros(3)  # the trusted turns' rotation vectors, each signed to agree with the sum
        self.not_deskewed: list[int] = []
        """scans with per-point times that were not deskewed: the time since the scan before was unknown"""
        self.sweep_shares: list[float] = []
        """each deskewed scan's sweep length over the time since the scan before (1: a sweep per scan)"""
        self.clock = SweepClock()
        self._sweep: Optional[tuple] = None
        self.sweep_estimate = SweepShareEstimate()
        """the sweep's share of the motion between scans, estimated from the scans where the recording does not say
        how far apart they are (:attr:`estimated_share`)"""
        self._previous_times: Optional[np.ndarray] = None
        self._view = None  # the last scan's free_space.RangeImage: the next step's free-space test's target
        self._previous_frame: Optional[np.ndarray] = None  # the last scan as KISS-ICP preprocessed (deskewed) it
        self._view_of: Optional[np.ndarray] = None  # the points self._view was made of
        self.violations: list[float] = []
        """each step's free-space violation against the previous scan, of the pose kept (0 with the free-space test
        off, NaN with the step check off)"""
        self.distrusted: list[int] = []
        """steps whose pose, after the deskewing passes, fails the free-space test (a repair that fits the map better
        than ICP's, or ICP's pose that passed on the scan deskewed by the prediction): kept, not trusted"""
        self.cleared: list[int] = []
        """steps flagged by the free-space test alone on the scan deskewed by the prediction whose pose passes it after
        the deskewing passes: ICP's pose kept, trusted"""

    @property
    def deskewed_scan(self) -> Optional[np.ndarray]:
        """The last scan deskewed by the share of its step that its sweep spans (:func:`deskew_points`), the keyframe
        a loop closure or a map should use; ``None`` where it was not deskewed."""
        return None if self._sweep is None else deskew_points(*self._sweep)

    def redeskew(self, keyframes: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """The keyframes (index -> points) of the scans not deskewed before :attr:`estimated_share` was known,
        deskewed by it, each once (:meth:`SweepShareEstimate.deskew_pending`); nothing before."""
        return self.sweep_estimate.deskew_pending(keyframes)

    @property
    def redeskew_due(self) -> bool:
        """Whether :meth:`redeskew` has keyframes to deskew now (:attr:`SweepShareEstimate.due`)."""
        return self.sweep_estimate.due

    @property
    def estimated_share(self) -> Optional[float]:
        """The sweep's share of the motion between scans, estimated from the first turning steps of a recording
        whose scans carry per-point times but not how far apart they are (:class:`SweepShareEstimate`); every scan
        after the estimate is deskewed with it. ``None`` until then, or where the recording says it."""
        return self.sweep_estimate.share

    @property
    def turn_axis(self) -> np.ndarray:
        """The axis the turn search turns about, in the sensor frame: the direction of the trusted steps' turns of
        more than :data:`TURN_AXIS_MIN_DEG` degrees (each rotation vector, signed to agree with the others, summed:
        a walker or a car turns about the vertical, wherever the sensor's mount points it); the sensor's z axis until
        the first such turn."""
        norm = float(np.linalg.norm(self._turns))
        return self._turns / norm if norm > 0 else np.array([0.0, 0.0, 1.0])

    def _learn_turn(self, step: np.ndarray) -> None:
        """Add a trusted ``step``'s rotation to :attr:`turn_axis` where it turned more than TURN_AXIS_MIN_DEG."""
        w, _ = motion_twist(step)
        if np.linalg.norm(w) > np.radians(TURN_AXIS_MIN_DEG):
            self._turns += w if w @ self.turn_axis >= 0 else -w

    @property
    def unrepaired(self) -> list[int]:
        """The flagged steps not trusted: their pose stayed ICP's (neither the turn search nor the re-registration
        fitted the map better, and the free-space test, where it alone flagged the step, does not pass it after the
        deskewing passes: :attr:`cleared`), or the final pose fails the free-space test (:attr:`distrusted`)."""
        repaired = (set(self.rescued) | set(self.turned) | set(self.cleared)) - set(self.distrusted)
        return [k for k in self.suspects if k not in repaired]

    @property
    def kiss_config(self) -> Any:
        """The KISS-ICP config in use (``None`` before the first scan)."""
        return self._kiss_config

    def _start(self, first_scan: np.ndarray) -> None:
        part = {name: require(f"kiss_icp.{name}", "KISS-ICP odometry") for name in
                ("threshold", "preprocess", "registration", "mapping", "voxelization")}  # fmt: skip
        if self._kiss_config is None:
            self.settings = self.settings.resolve(first_scan)
            self._kiss_config = self.settings.kiss_config()
        cfg = self._kiss_config
        self._parts = {
            "threshold": part["threshold"].get_threshold_estimator(cfg),
            "preprocessor": part["preprocess"].get_preprocessor(cfg),
            "registration": part["registration"].get_registration(cfg),
            "quick registration": part["registration"].get_registration(
                cfg.model_copy(
                    update={
                        "registration": cfg.registration.model_copy(
                            update={"max_num_iterations": self.settings.turn_search_iterations}
                        )
                    }
                )
            ),
            "map": part["mapping"].get_voxel_hash_map(cfg),
            "voxelize": part["voxelization"].voxel_down_sample,
        }

    def register(self, scan: Any, times: Optional[np.ndarray] = None, stamp: Optional[float] = None) -> np.ndarray:
        """Register the next scan (sensor frame; ``times``: its points' times, any unit, for deskewing; ``stamp``:
        the scan's time in seconds, where known) and return its pose."""
        pts = as_points(scan, name="scan", min_points=MIN_POINTS)
        if self._parts is None:
            self._start(pts)
        p, cfg = self._parts, self._kiss_config
        stamps, motion = self._deskewing(pts, times, stamp)
        frame = p["preprocessor"].preprocess(pts, stamps, motion)
        down = p["voxelize"](frame, cfg.mapping.voxel_size * 0.5)
        source = p["voxelize"](down, cfg.mapping.voxel_size * 1.5)
        guess = self.last_pose @ self.last_delta
        k = len(self.fits) + 1 if self._previous is not None else 0
        if k == 0:
            pose = guess
        else:
            deskew = None
            if len(stamps):
                share = self.sweep_shares[-1]

                def deskew(T: np.ndarray) -> np.ndarray:
                    """The scan as KISS-ICP preprocesses it, deskewed by the motion to the pose ``T``."""
                    return p["preprocessor"].preprocess(pts, stamps, motion_power(inverse(self.last_pose) @ T, share))

            icp_pose = self._align(source, guess)
            judged, trusted, why, violation, free = self._check(k, pts, source, guess, icp_pose, frame, deskew)
            pose = judged
            if len(stamps):  # deskewed by the predicted motion: again by the motion the step found, ICP from there
                pose, frame, down = self._deskew_again(pts, stamps, judged, frame, down)
                free = None
            # the free-space verdict on the pose the passes end at: a fast turn bends the scan deskewed by the
            # prediction, and ICP's pose on it is off by that bend until the next pass corrects it
            self._settle(k, pose, judged, trusted, why, violation, free)
        self._sweep = (
            (pts, times, motion_power(inverse(self.last_pose) @ pose, self.sweep_shares[-1])) if len(stamps) else None
        )
        deviation = inverse(guess) @ pose
        if k not in self.rescued and k not in self.turned:
            # a repaired step's deviation is the prediction's failure, not the sensor's noise
            p["threshold"].update_model_deviation(deviation)
        p["map"].update(down, pose)
        if k in self.not_deskewed and self.settings.estimate_sweep_share:
            step = inverse(self.last_pose) @ pose
            self.sweep_estimate.add(self._previous, self._previous_times, pts, times, step, index=k)
        self.last_delta = inverse(self.last_pose) @ pose
        self.last_pose = pose
        self._previous = pts
        self._previous_times = times
        self._previous_frame = frame
        return as_transform(pose, name="odometry pose")

    def _deskew_again(
        self,
        pts: np.ndarray,
        stamps: np.ndarray,
        pose: np.ndarray,
        frame: np.ndarray,
        down: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The deskewing passes after the first (``deskew_passes - 1``; none for a scan without per-point times):
        the scan ``pts`` deskewed again by the share of the motion to ``pose`` its sweep spans, and ICP from
        ``pose`` on it. Returns the pose, the deskewed scan and its map points (``frame`` and ``down`` as they are
        where no pass runs)."""
        p, cfg = self._parts, self._kiss_config
        for _ in range(self.settings.deskew_passes - 1 if len(stamps) else 0):
            step = motion_power(inverse(self.last_pose) @ pose, self.sweep_shares[-1])
            frame = p["preprocessor"].preprocess(pts, stamps, step)
            down = p["voxelize"](frame, cfg.mapping.voxel_size * 0.5)
            pose = self._align(p["voxelize"](down, cfg.mapping.voxel_size * 1.5), pose)
        return pose, frame, down

    def _deskewing(
        self, pts: np.ndarray, times: Optional[np.ndarray], stamp: Optional[float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """What KISS-ICP deskews the scan with: its point times normalized to the sweep, and the motion over the
        sweep. KISS-ICP takes the whole motion since the last scan (the constant-velocity prediction) as the
        sweep's; where scans are further apart than a sweep lasts (a 10 Hz sensor recorded at 2 Hz, ``--stride``)
        that over-corrects each scan by the ratio, so the prediction is cut to the share of it the sweep spans
        (:class:`SweepClock`). Where that share cannot be known the scan is not deskewed (:attr:`not_deskewed`)."""
        share = self.clock.share(pts, times, stamp)
        if times is None or self._previous is None or not self._kiss_config.data.deskew:
            return np.empty(0), self.last_delta  # no times, or the first scan: no motion to deskew with
        if share is None and self.clock.timed and self.estimated_share:
            share = self.estimated_share  # from the scans (a share of 0: the sweep does not move, nothing to deskew)
        if share is None:
            if self.clock.timed:
                self.not_deskewed.append(len(self.fits) + 1)
            return np.empty(0), self.last_delta
        self.sweep_shares.append(share)
        return normalized_times(times), motion_power(self.last_delta, share)

    def _align(self, source: np.ndarray, guess: np.ndarray) -> np.ndarray:
        """KISS-ICP's point-to-map ICP from ``guess`` with its adaptive kernel: on every k-th point first (about
        ``coarse_points`` of them), then on all from where that one stopped."""
        coarse = self._coarse(source)
        if coarse is not source:
            guess = self._icp(coarse, guess)
        return self._icp(source, guess)

    def _coarse(self, source: np.ndarray) -> np.ndarray:
        """Every k-th registration point, about ``coarse_points`` of them (``source`` itself where it has fewer
        than twice as many)."""
        n = self.settings.coarse_points
        return np.ascontiguousarray(source[:: len(source) // n]) if n and len(source) >= 2 * n else source

    def _icp(self, points: np.ndarray, start: np.ndarray, registration: str = "registration") -> np.ndarray:
        """KISS-ICP's point-to-map ICP of ``points`` from ``start`` with its adaptive kernel (``registration``:
        which of the parts, ``'quick registration'`` for the turn search's few iterations)."""
        sigma = self._parts["threshold"].get_threshold()
        return np.asarray(
            self._parts[registration].align_points_to_map(
                points=points,
                voxel_map=self._parts["map"],
                initial_guess=start,
                max_correspondance_distance=3 * sigma,
                kernel=sigma,
            )
        )

    def _check(
        self,
        k: int,
        pts: np.ndarray,
        source: np.ndarray,
        guess: np.ndarray,
        pose: np.ndarray,
        frame: np.ndarray,
        deskew: Optional[Callable[[np.ndarray], np.ndarray]] = None,
    ) -> tuple[np.ndarray, bool, str, Optional[Callable[[np.ndarray], float]], Optional[float]]:
        """The step check of scan ``k`` (``pts`` as recorded, ``frame`` as KISS-ICP preprocessed it: cut to the range
        and deskewed by the prediction; ``deskew``: pose -> the scan deskewed by the motion to that pose, for a scan
        with per-point times): ``pose`` (ICP's from the prediction ``guess``) kept, or the repaired pose (the turn
        search's, else the re-registration's) where it fits the map better. Returns that pose, whether it is
        trusted so far, why ICP's pose was suspect (:meth:`suspicion`), the free-space test (pose -> violation;
        ``None`` with the check off) that :meth:`_settle` asks of the final pose, and the returned pose's violation
        (``None`` where not measured)."""
        if not self.settings.safety_net:
            self.fits.append(float("nan"))
            self.violations.append(float("nan"))
            return pose, True, "", None, None
        map_points = self._parts["map"].point_cloud()
        voxel = self._kiss_config.mapping.voxel_size
        occupied = np.unique(_voxel_keys(map_points, voxel))  # once a step, for both poses' fits
        violation = self._free_space(frame, deskew)
        icp_pose, fit, free = pose, _fit(source, pose, occupied, voxel), violation(pose)
        why = self.suspicion(fit, guess, pose, violation=free)
        trusted = not why
        if not trusted:
            self.suspects.append(k)
            turned = self._turned_pose(source, guess, occupied, voxel, violation)
            if turned is not None:
                turned_fit = _fit(source, turned, occupied, voxel)
                if turned_fit > fit and not self.suspicion(turned_fit, guess, turned, slide=False):
                    self.turned.append(k)
                    pose, fit, trusted = turned, turned_fit, True
        if not trusted:
            rescued = self._rescued_pose(pts, source)
            if rescued is not None:
                rescued_fit = _fit(source, rescued, occupied, voxel)
                if rescued_fit > fit:
                    self.rescued.append(k)
                    pose, fit, trusted = rescued, rescued_fit, True
        self.fits.append(fit)
        return pose, trusted, why, violation, free if pose is icp_pose else None

    def _settle(
        self,
        k: int,
        pose: np.ndarray,
        judged: np.ndarray,
        trusted: bool,
        why: str,
        violation: Optional[Callable[[np.ndarray], float]],
        free: Optional[float],
    ) -> None:
        """The verdict on scan ``k``'s final ``pose`` (after the check, on ``judged``, and the deskewing passes;
        ``trusted`` and ``why``: the check's; ``free``: the final pose's free-space violation where the check
        measured it already, else ``None``). With the free-space test on, a pose that fails it there is not
        trusted (:attr:`distrusted`, and a suspect), and ICP's pose suspect only by the test on the scan deskewed
        by the prediction is trusted where it passes there (:attr:`cleared`). A trusted step's ``judged`` pose goes
        to the jump test's steps and the turn axis."""
        if violation is None:  # the step check is off
            return
        if free is None:
            free = violation(pose)
        self.violations.append(free)
        limit = self.settings.max_free_space_violation
        if limit is not None and trusted and free > limit:
            # it fits the map (a repair: better than ICP's), but still puts the scan where the previous one saw through
            self.distrusted.append(k)
            if k not in self.suspects:  # ICP's pose passed on the scan deskewed by the prediction, fails deskewed
                self.suspects.append(k)
            trusted = False
        elif limit is not None and not trusted and why == "free space" and free <= limit:
            self.cleared.append(k)  # the bend of the prediction's deskewing failed it, not the pose
            trusted = True
        if trusted:  # quiet or repaired: the jump test's measure of the recent motion, the turn search's axis
            step = inverse(self.last_pose) @ judged
            self.steps.append(float(np.linalg.norm(step[:3, 3])))
            self._learn_turn(step)

    def _free_space(
        self, frame: np.ndarray, deskew: Optional[Callable[[np.ndarray], np.ndarray]]
    ) -> Callable[[np.ndarray], float]:
        """The free-space test of the step to the scan ``frame`` (:meth:`_check`): pose -> the share of the scan, or
        of the previous scan, that the pose puts in space the other's sensor saw through (both in their sensor frame,
        deskewed; :class:`.free_space.ScanPair`). A scan with per-point times is deskewed by each pose's own motion
        (``deskew``): one bent by a wrong prediction's (a fifth of a 50 deg error at 2 Hz) violates the free space of
        its neighbour. 0 for every pose where the test is off. A scan without times keeps its range image for the
        next step."""
        if self.settings.max_free_space_violation is None:
            return lambda pose: 0.0
        previous = self._previous_frame
        target_view = self._view if self._view_of is previous else None
        if deskew is None:  # no per-point times: one scan for every pose
            pair = ScanPair(previous, frame, target_view=target_view, max_points=FREE_SPACE_POINTS)
            self._view, self._view_of = pair.source_view, frame
            return lambda pose: pair.violation(inverse(self.last_pose) @ pose).violation
        target_view = target_view or RangeImage(previous, BIN_DEG)

        def violation(pose: np.ndarray) -> float:
            pair = ScanPair(previous, deskew(pose), target_view=target_view, max_points=FREE_SPACE_POINTS)
            return pair.violation(inverse(self.last_pose) @ pose).violation

        return violation

    def _step_length(self, pose: np.ndarray) -> float:
        """Metres from the last pose to ``pose``."""
        return float(np.linalg.norm((inverse(self.last_pose) @ pose)[:3, 3]))

    def suspicion(
        self, fit: float, guess: np.ndarray, pose: np.ndarray, slide: bool = True, violation: float = 0.0
    ) -> str:
        """Why the step to ``pose`` (ICP's, from the prediction ``guess``, fitting the map by ``fit``, putting
        ``violation`` of a scan in the previous scan's free space or the other way round) is suspect: ``'free
        space'`` (more than ``max_free_space_violation``), ``'fit'`` (it fits the map far less than the recent
        steps), ``'slide'`` (ICP moved it far from the prediction; not asked with ``slide=False``, for a pose
        searched away from the prediction on purpose), ``'jump'`` (far longer than the recent trusted steps), or
        ``''`` when it is not."""
        cfg, voxel = self.settings, self._kiss_config.mapping.voxel_size
        if cfg.max_free_space_violation is not None and violation > cfg.max_free_space_violation:
            return "free space"
        recent = [f for f in self.fits[-cfg.recent_steps :] if np.isfinite(f)]
        if recent and fit < cfg.suspect_fit_ratio * float(np.median(recent)):
            return "fit"
        if slide and np.linalg.norm((inverse(guess) @ pose)[:3, 3]) > cfg.suspect_deviation_voxels * voxel:
            return "slide"
        trusted = self.steps[-cfg.recent_steps :]
        if cfg.suspect_step_factor > 0 and len(trusted) >= MIN_TRUSTED_STEPS:
            if (
                self._step_length(pose)
                > cfg.suspect_step_factor * float(np.median(trusted)) + cfg.suspect_step_voxels * voxel
            ):
                return "jump"
        return ""

    def _turned_pose(
        self,
        source: np.ndarray,
        guess: np.ndarray,
        occupied: np.ndarray,
        voxel: float,
        violation: Callable[[np.ndarray], float] = lambda pose: 0.0,
    ) -> Optional[np.ndarray]:
        """The turn search of a suspect step: ICP of the coarse subset from the prediction ``guess`` turned about
        :attr:`turn_axis` (the sensor's z axis until the walk has turned) by each of :func:`turn_offsets`
        (``turn_search_iterations`` iterations each), the placement fitting the map's ``occupied`` voxels best of those
        that pass the free-space test (``violation``: pose -> share; of all where none does), then ICP on all of
        ``source``; ``None`` when the search is off. A fast turn at 2 Hz leaves the constant-velocity
        prediction tens of degrees off in yaw, out of ICP's reach from there; one of the turned starts is within
        it."""
        offsets = turn_offsets(self.settings.turn_search_deg, self.settings.turn_search_step_deg)
        if not offsets:
            return None
        t0 = time.perf_counter()
        coarse, axis = self._coarse(source), self.turn_axis
        limit = self.settings.max_free_space_violation
        best, best_rank = guess, (False, -1.0)
        for degrees in offsets:
            T = self._icp(
                coarse, guess @ make_transform(rotation_about(axis, np.radians(degrees))), "quick registration"
            )
            rank = (limit is None or violation(T) <= limit, _fit(coarse, T, occupied, voxel))
            if rank > best_rank:
                best, best_rank = T, rank
        pose = self._icp(source, best)
        self.turn_seconds += time.perf_counter() - t0
        return pose

    def rescue_registration(self) -> GlobalRegistration:
        """The re-registration of suspect steps: the one given, else BUFFER-X with ``rescue_preset`` on scans of at
        most ``rescue_max_points`` points, built at the first call. Without the repetition check (0.7 s of a 1.75 s
        registration of a VLP-16 scan) and without a fit measured on the inputs: the pose is polished against the
        map and kept only where it fits the map better (:meth:`_check`)."""
        if self._rescue is None:
            from .global_registration import make_global_registration

            self._rescue = make_global_registration(
                "bufferx",
                self.settings.rescue_preset,
                repetition_check=False,
                measure_fit=False,
                max_points=self.settings.rescue_max_points,
            )
        return self._rescue

    def _rescued_pose(self, pts: np.ndarray, source: np.ndarray) -> Optional[np.ndarray]:
        """The pose of the scan by global registration onto the previous scan, polished against the map; ``None``
        where the registration found no pose."""
        t0 = time.perf_counter()
        result = self.rescue_registration()(pts, self._previous)
        self.rescue_seconds += time.perf_counter() - t0
        if result.fitness == 0 and len(result.correspondence_set) == 0:
            return None
        guess = self.last_pose @ np.asarray(result.transformation)
        return self._align(source, guess)


def turn_offsets(span_deg: float, step_deg: float) -> list[float]:
    """The turn search's yaw offsets from the prediction, degrees, nearest first: +-step, +-2 step ... up to
    +-``span_deg`` (none for a span of 0)."""
    n = int(np.floor(span_deg / step_deg + 1e-9)) if span_deg > 0 else 0
    return [sign * m * step_deg for m in range(1, n + 1) for sign in (1.0, -1.0)]


def compute_odometry(scans: Iterable[Any], config: Optional[Any] = None) -> list[np.ndarray]:
    """Poses ``T_world_sensor`` of every scan by KISS-ICP with the step check (``config``: an
    :class:`OdometryConfig` or a ``kiss_icp`` ``KISSConfig``)."""
    odometry = KissOdometry(config)
    poses = [odometry.register(scan) for scan in scans]
    if not poses:
        raise ValueError("no scans given")
    return poses
