"""Why a cloud pair cannot be registered, in the user's terms: the one home of every refusal message.

The checks run in a fixed order and name the first cause that holds, with the numbers that show it:

1. ``non_finite``: NaN / inf coordinates (input check, :func:`~bufferx_o3d.validation.check_values`);
2. ``too_few_points``: fewer than :data:`~bufferx_o3d.validation.MIN_POINTS` points, or too few for the smallest scale's patches (a patch
   holds that scale's share ``tau`` of the cloud: 0.5% for the local scale);
3. ``too_large`` / ``coincident`` / ``linear``: wider than 1,000 km, a point or a line (:func:`check_cloud`);
4. ``units_km`` / ``too_small``: under :data:`MIN_EXTENT_VOXELS` floor voxels across (5 cm at the 1 mm floor);
   kilometres when the points are also closer than the voxel floor;
5. ``units_mm`` / ``too_sparse``: most points have no neighbour within the largest patch radius (``r_max``, 5 m);
   millimetres when the cloud would be dense enough in metres (extent and spacing both out of the metric range);
6. ``flat``: a plane (lambda3 / lambda1 under :data:`FLAT_RATIO`): its shift and turn within itself are not
   determined by its shape;
7. ``flat`` / ``no_overlap``: the search ran and too few matches agree on one pose: ``flat`` when a cloud lies
   within 1% of its length and a tenth of a patch radius of a plane (a noisy plane, :data:`THIN_PATCH`),
   ``no_overlap`` otherwise;
8. ``ambiguous``: a pose was found, but a far rival (another pose, or the clouds as given) is supported and fits
   about as well (:mod:`bufferx_o3d.ambiguity`): the scene repeats itself, and the winner could be either.

Checks 1-3 raise :class:`~bufferx_o3d.validation.RefusalError` (a ``ValueError``) from the input checks; checks
4-6 (:func:`diagnose`, after bootstrapping) and 7 (after the inlier search) give the ``message`` of a failed
``BufferXResult``. Other causes that hold as well are named after the first (``Refusal.also``): a sparse cloud that
is also flat says so. Check 1 and the first half of 2 live in :mod:`~bufferx_o3d.validation`, beneath file I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Optional, Sequence

import numpy as np

from .config import BufferXConfig
from .sampling import extent, nearest_neighbours
from .validation import MIN_POINTS, Refusal, refuse

LINEAR_RATIO = 1e-8
"""lambda2 / lambda1 below this: collinear points (spread across the line under 1e-4 of the spread along it)"""
FLAT_RATIO = 1e-8
"""lambda3 / lambda1 below this: a flat cloud (thickness under 1e-4 of its length: a 100 m plane within 1 cm)"""
NOISY_FLAT_RATIO = 1e-4
THIN_PATCH = 0.1
"""a search that found no pose on a cloud whose points lie within 1% of its length (lambda3 / lambda1 under
:data:`NOISY_FLAT_RATIO`) and within this share of the smallest patch radius (standard deviation) of one plane names
it ``flat``: a noisy plane. Checked only after the search, since a few objects on a floor make a thin cloud
registrable; a street scan (metres of height over tens of metres) or a room lies far above both."""
MAX_EXTENT = 1e6
"""clouds wider than this (1,000 km) are refused before anything runs: its square and its count of 1 mm voxels are
the largest the eigenvalues and Open3D's voxel grid hold"""
MIN_EXTENT_VOXELS = 50
"""a cloud narrower than this many floor voxels (``min_voxel_size``) cannot be told from a rotated copy of itself"""
MAX_ISOLATED_SHARE = 0.95
"""more points than this share with no other point within ``r_max``: too sparse for any patch"""
NN_QUERIES = 1000
NN_MAX_SUPPORT = 50_000
NN_FIRST_SUPPORT = 5_000
""":func:`isolated_share` tries a random subset of this many points before one of :data:`NN_MAX_SUPPORT`"""
SPACING_SUPPORT = 200_000


# --------------------------------------------------------------------------------------------- input checks
def check_cloud(points: np.ndarray, name: str) -> None:
    """Raise for clouds that no registration can use: wider than :data:`MAX_EXTENT`, coincident or collinear."""
    lo, hi = extent(points)
    box = float((hi - lo).max())
    if not box <= MAX_EXTENT:  # before any square of a coordinate overflows, or a 1 mm voxel index does
        raise refuse(
            "too_large",
            f"{name} is {box:.2g} m across, more than the {MAX_EXTENT:.0g} m BUFFER-X handles: the coordinates "
            "are not in metres, or the clouds are not scans of one place; give the coordinates in metres",
        )
    g = CloudGeometry(points, name)
    if g.coincident:
        raise refuse("coincident", f"{name}: all {len(points)} points coincide; there is no geometry to register")
    if g.linearity <= LINEAR_RATIO:
        raise refuse(
            "linear",
            f"{name}: the points are collinear (eigenvalue ratios lambda2/lambda1 {g.linearity:.1e}, "
            f"lambda3/lambda1 {g.flatness:.1e}, along {_m(g.sizes[0])}); a rotation about their line cannot be "
            "determined",
        )


# ----------------------------------------------------------------------------------------------- geometry
@dataclass
class CloudGeometry:
    """What the diagnosis measures on one cloud: principal sizes, eigenvalue ratios and point spacing."""

    points: np.ndarray
    name: str
    seed: int = 0
    eigenvalues: np.ndarray = field(init=False)
    """of the covariance, descending"""
    sizes: np.ndarray = field(init=False)
    """max - min of the points along each principal axis, descending"""

    def __post_init__(self):
        pts = self.points[:: max(1, len(self.points) // 20000)]
        centred = pts - pts.mean(axis=0)
        w, v = np.linalg.eigh(centred.T @ centred / max(len(pts) - 1, 1))
        self.eigenvalues = np.maximum(w[::-1], 0.0)
        proj = (self.points - pts.mean(axis=0)) @ v[:, ::-1]
        lo, hi = extent(proj)
        self.sizes = hi - lo

    @property
    def coincident(self) -> bool:
        return float(self.sizes[0]) <= 1e-9 * max(1.0, float(np.abs(self.points).max()))

    @property
    def linearity(self) -> float:
        """lambda2 / lambda1"""
        return float(self.eigenvalues[1] / max(self.eigenvalues[0], 1e-300))

    @property
    def flatness(self) -> float:
        """lambda3 / lambda1"""
        return float(self.eigenvalues[2] / max(self.eigenvalues[0], 1e-300))

    @property
    def flat(self) -> bool:
        return self.flatness < FLAT_RATIO

    @property
    def extent(self) -> float:
        return float(self.sizes.max())

    @cached_property
    def spacing(self) -> float:
        """Median distance from a point to its nearest other point (among a random :data:`SPACING_SUPPORT` points
        of larger clouds: an upper bound, within a factor (N / SPACING_SUPPORT)^(1/2) on surfaces)."""
        rng = np.random.default_rng(self.seed)
        pts = self.points
        if len(pts) > SPACING_SUPPORT:
            pts = pts[rng.choice(len(pts), SPACING_SUPPORT, replace=False)]
        return float(np.median(neighbour_distances(pts, rng)))

    def region(self) -> str:
        """'over 3.2e+04 m x 3.2e+04 m (1e+09 m2)' and the like."""
        a, b, c = (float(x) for x in self.sizes)
        if self.flat:
            return f"over {_m(a)} x {_m(b)} ({a * b:.2g} m2)"
        return f"over {_m(a)} x {_m(b)} x {_m(c)}"

    def shape_note(self) -> str:
        return f"flat (lambda3/lambda1 = {self.flatness:.1e})" if self.flat else ""


def neighbour_distances(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Distances from up to :data:`NN_QUERIES` random points of ``points`` to their nearest other point."""
    queries = points[rng.choice(len(points), min(len(points), NN_QUERIES), replace=False)]
    return np.sqrt(nearest_neighbours(points, queries, 2, squared=True)[1][:, 1].astype(np.float64))


def isolated_share(points: np.ndarray, radius: float, rng: np.random.Generator) -> float:
    """Share of points with no other point within ``radius``: on a random subset of :data:`NN_FIRST_SUPPORT` points
    first, then of :data:`NN_MAX_SUPPORT` (a subset's distances bound the cloud's from above, so a subset with
    neighbours proves the cloud has them, in a fraction of the time on dense clouds: 5 of 42 ms on a 120k-point
    LiDAR scan), on the whole cloud when both subsets look sparse."""
    for support in (NN_FIRST_SUPPORT, NN_MAX_SUPPORT):
        if len(points) > support:
            sub = points[rng.choice(len(points), support, replace=False)]
            share = float((neighbour_distances(sub, rng) > radius).mean())
            if share <= MAX_ISOLATED_SHARE:
                return share
    return float((neighbour_distances(points, rng) > radius).mean())


def _m(x: float) -> str:
    return f"{x:.2g} m"


# ------------------------------------------------------------------------------------ after bootstrapping
def diagnose(
    source: np.ndarray,
    target: np.ndarray,
    config: BufferXConfig,
    voxel_size: float,
    radii: dict[str, float],
    voxelized: tuple[np.ndarray, np.ndarray],
    names: tuple[str, str] = ("source", "target"),
) -> Optional[Refusal]:
    """The first reason (checks 4-6 of the module) why the bootstrapped pair cannot be registered, or None.

    ``source`` / ``target``: the (centred) clouds as given; ``voxelized``: both at the bootstrapped ``voxel_size``;
    ``names``: what the messages call them.
    """
    clouds = list(zip((source, target), voxelized, names))
    for cloud, down, name in clouds[:1] if target is source else clouds:
        found = _diagnose_cloud(CloudGeometry(cloud, name, config.seed), down, config, voxel_size, radii)
        if found is not None:
            return found
    smallest = min(radii[s] for s in config.scales)
    if min(len(v) for v in voxelized) < MIN_POINTS or smallest < voxel_size:  # not explained by the geometry
        return Refusal(
            "too_small",
            f"the bootstrapped voxel grid cannot be registered: {min(len(v) for v in voxelized)} points at voxel "
            f"{voxel_size:.3g} m (at least {MIN_POINTS} are needed), smallest patch radius {smallest:.3g} m",
        )
    return None


def _diagnose_cloud(
    g: CloudGeometry, voxelized: np.ndarray, cfg: BufferXConfig, voxel_size: float, radii: dict[str, float]
) -> Optional[Refusal]:
    boot = cfg.bootstrapping
    floor, r_max = boot.min_voxel_size, boot.r_max
    tau = dict(zip(("global", "middle", "local"), boot.tau_radius))
    scale = min(cfg.scales, key=lambda s: tau[s])  # the scale with the smallest patches
    note = g.shape_note()
    also = f"; also {note}" if note else ""
    # 4. narrower than the voxel floor allows
    if g.extent < MIN_EXTENT_VOXELS * floor:
        if g.spacing < floor:
            return Refusal(
                "units_km",
                f"{g.name} looks like kilometres, not metres: it is {_m(g.extent)} across with points "
                f"about {_m(g.spacing)} apart, below BUFFER-X's {_m(floor)} voxel floor (at least "
                f"{_m(MIN_EXTENT_VOXELS * floor)} across is needed); give the coordinates in metres{also}",
                ("flat",) if note else (),
            )
        return Refusal(
            "too_small",
            f"{g.name} is too small: {_m(g.extent)} across with {len(g.points)} points about {_m(g.spacing)} apart; "
            f"with BUFFER-X's {_m(floor)} voxel floor at least {_m(MIN_EXTENT_VOXELS * floor)} across is needed, "
            f"in metres{also}",
            ("flat",) if note else (),
        )
    # 5. patches of at most r_max find no neighbours
    rng = np.random.default_rng(cfg.seed)
    isolated = isolated_share(voxelized, r_max, rng)
    if isolated > MAX_ISOLATED_SHARE:
        # in millimetres: a thousandth of the extent is still wide enough, a thousandth of the spacing leaves
        # neighbours within r_max, and the points are enough for every scale's patches to hold MIN_POINTS
        enough = len(g.points) * min(boot.tau_radius) >= MIN_POINTS
        if g.extent / 1000 >= MIN_EXTENT_VOXELS * floor and g.spacing / 1000 < r_max / 2 and enough:
            return Refusal(
                "units_mm",
                f"{g.name} looks like millimetres, not metres: it is {_m(g.extent)} across with points about "
                f"{_m(g.spacing)} apart, while patches reach at most r_max = {_m(r_max)} and {isolated:.0%} of the "
                f"points have no neighbour that close; give the coordinates in metres{also}",
                ("flat",) if note else (),
            )
        return Refusal(
            "too_sparse",
            f"{g.name} is too sparse for its extent: {len(g.points)} points {g.region()}, {_m(g.spacing)} apart "
            f"(median nearest neighbour) against a voxel of {_m(voxel_size)} and patches of at most r_max = "
            f"{_m(r_max)}: {isolated:.0%} of the points have no neighbour within a patch{also}",
            ("flat",) if note else (),
        )
    # 2, after voxelization: too few points for the smallest scale's share
    per_patch = tau[scale] * len(voxelized)
    if per_patch < 1:
        after = f" after voxelization at {_m(voxel_size)}" if len(voxelized) < len(g.points) else ""
        middle = tau["middle"]
        fewer = f" (the middle scale alone, BufferXConfig.preset('fast'), needs {np.ceil(1 / middle):.0f})"
        return Refusal(
            "too_few_points",
            f"{g.name} has too few points for the {scale} scale's patches: {len(voxelized)} points{after}, of which "
            f"a patch holds {tau[scale]:.1%} = {per_patch:.2g}; at least {np.ceil(1 / tau[scale]):.0f} are needed"
            f"{fewer if tau[scale] < middle else ''}{also}",
            ("flat",) if note else (),
        )
    # 6. a plane
    if g.flat:
        return Refusal(
            "flat",
            f"{g.name} is flat (lambda3/lambda1 = {g.flatness:.1e}, {len(g.points)} points {g.region()}): a plane's "
            "shift and turn within itself are not determined by its shape, only by where its points happen to lie, "
            "which a second scan does not repeat",
        )
    return None


# ------------------------------------------------------------------------------------ after the search
def no_pose(
    config: BufferXConfig,
    what: str,
    num_inliers: int,
    num_matches: int,
    clouds: Sequence[tuple[np.ndarray, str]] = (),
    patch_radius: float = 0.0,
) -> Refusal:
    """Why the inlier search (``what`` 'consensus') or the solver (``what`` 'solver') found no pose.

    The clouds passed every geometric check. If one of ``clouds`` (points, name) is a noisy plane, within 1% of its
    length (:data:`NOISY_FLAT_RATIO`) and within :data:`THIN_PATCH` of the smallest ``patch_radius`` (standard
    deviation) of one plane, the cause is ``flat``: its patches are all discs with random bumps. Otherwise no part of
    the clouds matches: ``no_overlap``."""
    counted = (
        f"only {num_inliers} consensus inliers among {num_matches} matches"
        if what == "consensus"
        else f"the solver kept only {num_inliers} inliers of the consensus"
    )
    needed = f"(at least {config.matching.min_inliers} are needed)"
    for points, name in clouds if patch_radius > 0 else ():
        g = CloudGeometry(points, name, config.seed)
        thickness = float(np.sqrt(g.eigenvalues[2]))
        if g.flatness < NOISY_FLAT_RATIO and thickness < THIN_PATCH * patch_radius:
            a, b = (float(x) for x in g.sizes[:2])
            return Refusal(
                "flat",
                f"no pose found: {counted} {needed}; {name} is a noisy plane: its points lie within {_m(thickness)} "
                f"(standard deviation; lambda3/lambda1 = {g.flatness:.1e}) of a plane over {_m(a)} x {_m(b)}, under "
                f"{THIN_PATCH:.0%} of the smallest patch radius {_m(patch_radius)}, so its patches all look alike "
                "and its shift and turn within the plane are not determined",
            )
    return Refusal("no_overlap", f"no overlap found: {counted} {needed}; the clouds share no part that matches")


def ambiguous(rivalry: str) -> Refusal:
    """The refusal of a pose whose margin over its runner-up is not decisive; ``rivalry`` is
    :meth:`bufferx_o3d.ambiguity.Rivalry.describe`."""
    return Refusal(
        "ambiguous",
        f"ambiguous: a far pose is nearly as well supported as the best one, or the best one shifted or turned far fits the "
        f"scene's edges nearly as well, {rivalry}; the scene repeats "
        "itself (a symmetric room, identical doors or buildings, random points), so either pose could be the true "
        "one (the runner-up is on the result)",
    )
