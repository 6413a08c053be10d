"""Free-space check: a pose that puts one scan's points where the other scan's sensor saw through is wrong.

A LiDAR (or depth camera) scan in its sensor's frame says more than where surfaces are: along each ray, the space
between the sensor and the first return is empty. A right relative pose places the other scan's points on or
behind the surfaces this sensor saw, or outside its view; a wrong one (a half turn in a symmetric room, a wall laid
onto another wall, a look-alike building one block along) places many of them in front of them, in space the
sensor saw through. Registration cannot fake this: it scores how well points meet surfaces, never what lies
between a surface and the sensor.

Each scan's view is binned by azimuth and elevation (``bin_deg``); a bin's nearest return is how far its sensor
saw clear in that direction, judged by the nearest return of the bin's neighbourhood (``NEIGHBOURHOOD``: 2 bins
above and below, 1 to either side, so that a point between two of a sparse sensor's rings meets the nearer). A point
of the other scan, moved by the pose, violates free space when it falls in a bin with a return and lies nearer than
that by more than the tolerance: the larger of ``tolerance`` metres and ``relative_tolerance`` of the range (range
noise, the bin's width), plus the spread of the nearest returns around the bin (a surface seen at a grazing angle,
such as the ground far out, changes range quickly from bin to bin). The check runs both ways (source in the
target's view, target in the source's) and reports the larger share of points that violate.

It needs scans in their sensor's frame (origin at the sensor), as LiDAR drivers and depth cameras give them; fused
fragments (Open3D's multiway registration) have no single viewpoint and skip it. Moving objects violate free space
too: a 4.5 m car in one real KITTI scan and not the other puts about 3 % of the scan there.
``docs/slam-cli.md`` has the threshold, the measurements it was chosen from and what moving objects cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bufferx_o3d.transforms import inverse, transform_points

NEIGHBOURHOOD = (2, 1)
"""bins above and below, and to either side, of a bin's neighbourhood"""


@dataclass(frozen=True)
class FreeSpace:
    """How much of each scan a pose puts in space the other scan's sensor saw through."""

    violation: float
    """the larger of the two directions' shares (of all points of the scan moved) that violate free space"""
    source_in_target: float
    target_in_source: float
    seen: float
    """share of the source's points that fall in a bin of the target's view with a return (the evidence)"""


class RangeImage:
    """A scan's nearest return per azimuth-elevation bin, seen from its sensor (the origin), and the nearest and
    farthest of those over each bin's ``NEIGHBOURHOOD`` (5 x 3 bins): a point of the other scan between two of this
    sensor's beams is judged against the nearer, and the spread tolerates surfaces seen at a grazing angle."""

    def __init__(self, points: np.ndarray, bin_deg: float):
        if not bin_deg > 0:
            raise ValueError(f"bin_deg must be positive, got {bin_deg}")
        self.bin = np.deg2rad(float(bin_deg))
        self.columns = int(np.ceil(2 * np.pi / self.bin))
        self.rows = int(np.ceil(np.pi / self.bin)) + 1
        pts = np.asarray(points, dtype=np.float64)
        ranges = np.linalg.norm(pts, axis=1)
        keep = ranges > 0
        nearest = np.full(self.rows * self.columns, np.inf)
        np.minimum.at(nearest, self.cells(pts[keep]), ranges[keep])
        grid = nearest.reshape(self.rows, self.columns)
        self._returns = np.isfinite(nearest)
        rows, cols = NEIGHBOURHOOD
        padded = np.pad(grid, ((rows, rows), (0, 0)), constant_values=np.inf)
        far = np.where(np.isfinite(padded), padded, -np.inf)
        around, farthest = np.full_like(grid, np.inf), np.full_like(grid, -np.inf)
        for dr in range(2 * rows + 1):
            for dc in range(-cols, cols + 1):
                np.minimum(around, np.roll(padded[dr : dr + self.rows], dc, axis=1), out=around)
                np.maximum(farthest, np.roll(far[dr : dr + self.rows], dc, axis=1), out=farthest)
        self._around = around.reshape(-1)
        self._spread = (farthest - around).reshape(-1)  # inf - inf is nan only where no bin around has a return
        self.min_range = float(ranges[keep].min()) if keep.any() else np.inf

    def cells(self, points: np.ndarray) -> np.ndarray:
        """The bin of each point (row-major index into the rows x columns grid)."""
        x, y, z = points[:, 0], points[:, 1], points[:, 2]
        column = np.floor((np.arctan2(y, x) + np.pi) / self.bin).astype(np.int64) % self.columns
        row = np.floor((np.arctan2(z, np.hypot(x, y)) + np.pi / 2) / self.bin).astype(np.int64)
        return np.clip(row, 0, self.rows - 1) * self.columns + column

    def violations(
        self, points: np.ndarray, tolerance: float, relative_tolerance: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Which ``points`` (in this scan's sensor frame) lie in front of the nearest return around their bin by
        more than the tolerance, and which fall in a bin with a return at all (the evidence). Points nearer the
        sensor than its nearest return anywhere (its blind zone) are never counted."""
        r = np.linalg.norm(points, axis=1)
        cells = self.cells(points)
        seen = self._returns[cells] & (r > self.min_range)
        near = np.where(seen, self._around[cells], 0.0)
        spread = np.where(seen, self._spread[cells], 0.0)
        return seen & (r < near - np.maximum(tolerance, relative_tolerance * near) - spread), seen


def _every_kth(points: np.ndarray, most: "int | None") -> np.ndarray:
    """Every k-th of ``points``, at most ``most`` of them (all where ``most`` is None or not exceeded)."""
    if most is None or len(points) <= most:
        return points
    return points[:: -(-len(points) // most)]


BIN_DEG = 1.0
"""degrees: the azimuth and elevation bins of a scan's view (:class:`RangeImage`)"""
MAX_VIOLATION = 0.015
"""the share of a scan a right pose may put in space the other scan's sensor saw through: the loop closures' and the
odometry's step check's default (closures of the handheld walks, lap and real KITTI scans of the tuning seeds: right
poses at most 0.6 %, wrong ones at least 3.9 %; the Livox walk's consecutive scans: right steps at most 1.0 %)"""


class ScanPair:
    """Two scans in their sensor's frames, each binned once (:class:`RangeImage`), for the free-space violation of
    any number of poses between them (the odometry weighs several poses of each scan). ``target_view`` /
    ``source_view``: range images made before, with the same ``bin_deg`` (the odometry keeps a scan's for the next
    step, where that scan is the target). ``max_points``: the shares are measured on every k-th point of each scan,
    at most this many (the range images keep every point); None: on all."""

    def __init__(
        self,
        target: np.ndarray,
        source: np.ndarray,
        bin_deg: float = BIN_DEG,
        tolerance: float = 0.1,
        relative_tolerance: float = 0.05,
        target_view: "RangeImage | None" = None,
        source_view: "RangeImage | None" = None,
        max_points: "int | None" = None,
    ) -> None:
        source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
        if not len(source) or not len(target):
            raise ValueError("the free-space check needs two non-empty scans")
        self.target_view = target_view or RangeImage(target, bin_deg)
        self.source_view = source_view or RangeImage(source, bin_deg)
        self.source, self.target = _every_kth(source, max_points), _every_kth(target, max_points)
        self.tolerance, self.relative_tolerance = tolerance, relative_tolerance

    def violation(self, T_target_source: np.ndarray) -> FreeSpace:
        """How much of each scan ``T_target_source`` puts in space the other's sensor saw through."""
        T = np.asarray(T_target_source, dtype=np.float64)
        tol, rel = self.tolerance, self.relative_tolerance
        s_in_t, seen = self.target_view.violations(transform_points(T, self.source), tol, rel)
        t_in_s, _ = self.source_view.violations(transform_points(inverse(T), self.target), tol, rel)
        a, b = float(s_in_t.mean()), float(t_in_s.mean())
        return FreeSpace(max(a, b), a, b, float(seen.mean()))


def free_space_violation(
    target: np.ndarray,
    source: np.ndarray,
    T_target_source: np.ndarray,
    bin_deg: float = BIN_DEG,
    tolerance: float = 0.1,
    relative_tolerance: float = 0.05,
) -> FreeSpace:
    """How much of each scan ``T_target_source`` puts in space the other's sensor saw through (both scans in their
    sensor's frame; see the module doc). ``tolerance`` in metres, ``relative_tolerance`` a share of the range."""
    return ScanPair(target, source, bin_deg, tolerance, relative_tolerance).violation(T_target_source)
