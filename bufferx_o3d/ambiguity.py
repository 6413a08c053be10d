"""Know the rival: the best hypothesis far from the winner, and the margin by which the winner beats it.

The hierarchical inlier search (Sec. 4.3) keeps the hypothesis that the most matches agree with. When the scene
repeats itself (a room against its own half turn, a corridor of identical doors, a street of identical buildings, a
volume of random points) a second, far pose can be almost as well supported, and the winner is then a coin toss
that no count of inliers reveals. Two measures of the runner-up, taken after the winner's pose is final:

* its **support**: the runner-up is the hypothesis (one per mutual match, as in Eq. 10) with the most consensus
  inliers among the matches the winner does *not* explain, its pivot one of them, and far from the winner: turning
  the source by more than ``far_angle_deg`` more, or moving the winner's consensus inliers by a median of more than
  ``far_distance_factor`` x the solver's inlier distance (closer poses are the winner itself, up to the noise of a
  single match's pose). ``support_margin`` = winner's consensus inliers / runner-up's.
* its **fit**, a check the networks cannot fake: the share of the voxelized source points that land within
  ``refinement.fine_factor`` voxels of a target point (Open3D's fitness) under the winner, under the runner-up
  (Kabsch on its inliers, then the same local refinement as the winner's) and under the identity (the placement
  the clouds came in, when it is far from the winner), all on the same random points. ``fitness_margin`` = the
  winner's fitness / the best of the others'. A volume of random points fits any placement about as well as any
  other; a symmetric room fits its turn as well as the truth.

``margin`` = ``support_margin``, in the units of the decision the search takes (consensus inliers): how many times
more matches agree with the winner than with its best far rival; 1 is a tie. ``success`` needs
``margin >= ambiguity.min_margin``. The fitness margin is reported beside it and not used: on the tuning pairs
(``benchmarks/calibration.py``, ``docs/success-flag.md``) LiDAR scans fit the identity and a far rival about as
well as the truth (the dense rings near the sensor land on the ground under any level placement), so it would
refuse right outdoor pairs before it refused a symmetric room; ``ambiguity.fit_rivals`` off skips the fits (and
the runner-up's refinement) for callers that judge the pose by other means. The threshold and how it was chosen
are in ``docs/success-flag.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .config import BufferXConfig
from .inlier_search import ScaleMatches, consensus_maximization
from .refinement import Surface, refine_pose
from .sampling import extent, neighbourhood_eigenvalues, random_subset, voxel_down
from .solvers import kabsch, solve_consensus
from .transforms import make_transform, rotation_about, rotation_angle, transform_points


@dataclass
class Hypothesis:
    """A pose with its support: ``transformation`` maps the source into the target frame (the caller's frames)."""

    transformation: np.ndarray
    num_inliers: int
    """consensus inliers (Eq. 10); for a runner-up, among the matches the winner does not explain"""
    fitness: float
    """share of the voxelized source points within ``refinement.fine_factor`` voxels of a target point (NaN where
    ``ambiguity.fit_rivals`` is off)"""


@dataclass
class Rivalry:
    """The winner against its runner-up and the identity: what :attr:`BufferXResult.margin` is made of."""

    winner: Hypothesis
    runner_up: Optional[Hypothesis]
    """None when no match outside the winner's consensus supports a far pose"""
    identity_fitness: Optional[float]
    """the fitness of the clouds as given; None when the identity is not far from the winner"""
    support_margin: float
    fitness_margin: float
    min_margin: float
    repetition: Optional[Repetition] = None
    """the winner against its own far translations (None when ``ambiguity.min_repetition_margin`` is 0)"""
    min_repetition_margin: float = 0.0

    @property
    def margin(self) -> float:
        """The decision's margin, ``support_margin``: 1 is a tie, inf when nothing far competes."""
        return self.support_margin

    @property
    def repetition_margin(self) -> float:
        """:attr:`Repetition.margin`; inf without the check."""
        return self.repetition.margin if self.repetition is not None else float("inf")

    @property
    def supported(self) -> bool:
        """The support margin is decisive."""
        return self.min_margin == 0 or self.margin >= self.min_margin

    @property
    def unrepeated(self) -> bool:
        """No far translation or turn of the winner fits the structure nearly as well."""
        return self.min_repetition_margin == 0 or self.repetition_margin >= self.min_repetition_margin

    @property
    def decisive(self) -> bool:
        return self.supported and self.unrepeated

    def describe(self) -> str:
        """'margin 1.2 (support 7 vs 6 inliers, fitness 0.80 vs 0.79 of the runner-up, 0.81 of the identity)'"""
        r = self.runner_up
        rival = f"support {self.winner.num_inliers} vs {r.num_inliers if r else 0} inliers"
        if np.isnan(self.fitness_margin):  # the fits were not weighed (ambiguity.fit_rivals off)
            return f"margin {self.margin:.3g} ({rival} of the runner-up)" + self._describe_repetition()
        fits = [f"{r.fitness:.3f} of the runner-up"] if r else []
        if self.identity_fitness is not None:
            fits.append(f"{self.identity_fitness:.3f} of the identity")
        fit = f", fitness {self.winner.fitness:.3f} vs " + " and ".join(fits) if fits else ""
        text = f"margin {self.margin:.3g} ({rival}; fitness margin {self.fitness_margin:.3g}{fit})"
        return text + self._describe_repetition()

    def _describe_repetition(self) -> str:
        rep = self.repetition
        if rep is None or rep.shift is None:
            return ""
        about = "" if rep.turn_axis is None else " about ({:.2f}, {:.2f}, {:.2f})".format(*rep.turn_axis)
        moved = (
            f"turned by {rep.turn_deg:.0f} deg{about}"
            if rep.turn_deg
            else f"shifted by {np.linalg.norm(rep.shift):.3g}"
        )
        return (
            f"; repetition margin {rep.margin:.3g} (the placement {moved} "
            f"fits {rep.shifted_fitness:.3f} of the structure, the winner {rep.winner_fitness:.3f})"
        )


@dataclass
class Repetition:
    """The winner against its own translations (:func:`translated_rivals`): how well the winner's placement of the
    source fits the target's structure, and how well the best far *translated* placement does."""

    shift: Optional[np.ndarray]
    """the best far translation (3,), in the target's frame, applied after the winner; None when none was found"""
    winner_fitness: float
    """share of the source's structure points (coarse voxels off a plane) within 1.5 coarse voxels of a target
    structure point under the winner"""
    shifted_fitness: float
    """the same under the shifted placement (0 without one)"""
    voxel: float
    """the coarse voxel the structure is taken at"""
    turn_deg: float = 0.0
    """the best far placement's turn from the winner's in degrees: 0 for a translation, 90 / 180 / 270 for the
    winner turned about one of the axes of :func:`turns` (``ambiguity.repetition_turns``)"""
    turn_axis: Optional[np.ndarray] = None
    """the axis of that turn (unit, target frame); None for a translation"""

    @property
    def margin(self) -> float:
        """winner's structure fitness / the shifted placement's: 1 is a tie; inf when no far shift was found (too few
        structure points to tell: no evidence of a repetition) or none fits anything."""
        if self.shift is None:
            return float("inf")
        return _ratio(self.winner_fitness, self.shifted_fitness)


def pose_gap(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray) -> tuple[float, float]:
    """(rotation between the two poses in degrees, median distance between ``points`` moved by each)."""
    angle = rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])
    if len(points) == 0:
        return angle, float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    moved = float(np.median(np.linalg.norm(transform_points(T_a, points) - transform_points(T_b, points), axis=1)))
    return angle, moved


def is_far(T_a: np.ndarray, T_b: np.ndarray, points: np.ndarray, distance: float, config: BufferXConfig) -> bool:
    """Whether ``T_b`` is another pose than ``T_a`` (not the same up to a single match's noise), judged at
    ``points`` (the winner's consensus inliers) against the solver's inlier ``distance``."""
    a = config.ambiguity
    angle, moved = pose_gap(T_a, T_b, points)
    return angle > a.far_angle_deg or moved > a.far_distance_factor * distance


def runner_up_support(
    source: np.ndarray,
    target: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    winner_mask: np.ndarray,
    T_winner: np.ndarray,
    distance: float,
    config: BufferXConfig,
) -> np.ndarray:
    """The runner-up's consensus inliers (a mask over all matches): Eq. 10 among the matches outside
    ``winner_mask``, with pivots far from ``T_winner`` only (:func:`is_far`). Rows are the search's matches in the
    centred frames, with one hypothesis ``(rotations[i], translations[i])`` each."""
    outside = np.flatnonzero(~winner_mask)
    mask = np.zeros(len(source), dtype=bool)
    if len(outside) == 0:
        return mask
    anchors = source[winner_mask]
    R, t = rotations[outside], translations[outside].copy()
    a = config.ambiguity
    # the same test as is_far, vectorized over the hypotheses
    cos = np.clip((np.einsum("ij,nij->n", T_winner[:3, :3], R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.degrees(np.arccos(cos))
    sample = anchors[:: max(1, len(anchors) // 64)] if len(anchors) else np.zeros((1, 3))
    here = transform_points(T_winner, sample)
    moved = np.median(np.linalg.norm(np.einsum("nij,mj->nmi", R, sample) + t[:, None] - here[None], axis=2), axis=1)
    near = (angle <= a.far_angle_deg) & (moved <= a.far_distance_factor * distance)
    if near.all():
        return mask
    t[near] = np.inf  # a pivot near the winner is the winner again: it supports nothing
    m = config.matching
    rival = ScaleMatches("rival", source[outside], target[outside], R, t, np.zeros(len(outside)))
    _, _, inliers = consensus_maximization(
        [rival], m.inlier_factor * distance, m.range_factor * np.pi / config.patch.sectors
    )
    mask[outside[inliers]] = True
    return mask


def weigh_rivals(
    source_voxels: np.ndarray,
    target_voxels: np.ndarray,
    search_source: np.ndarray,
    search_target: np.ndarray,
    rotations: np.ndarray,
    translations: np.ndarray,
    winner_mask: np.ndarray,
    T_winner: np.ndarray,
    distance: float,
    voxel_size: float,
    identity: np.ndarray,
    config: BufferXConfig,
    rng: np.random.Generator,
    radius: Optional[float] = None,
) -> tuple[Rivalry, Optional[np.ndarray]]:
    """The winner ``T_winner`` (its final pose) against the runner-up and the ``identity`` (the caller's identity
    in these frames). All inputs are in the pipeline's centred frames: the voxelized clouds, the search's matches
    with their hypotheses and the consensus ``winner_mask``. Returns the :class:`Rivalry` (poses still centred)
    and the runner-up's inlier mask (None without a runner-up). ``radius`` (the smallest patch radius) sets the scale
    of :func:`translated_rivals`, run when ``ambiguity.min_repetition_margin`` > 0."""
    # the repetition check draws from a generator of its own, so that its margin (which success uses) does not
    # depend on whether the fits below (which it does not) drew from ``rng``: fit_rivals on or off, the same flag
    repetition_rng = np.random.default_rng(int(rng.integers(2**63)))
    anchors = search_source[winner_mask]
    rival_mask = runner_up_support(
        search_source, search_target, rotations, translations, winner_mask, T_winner, distance, config
    )
    ref = config.refinement
    fine = ref.fine_factor * voxel_size
    fit = config.ambiguity.fit_rivals
    T_rival = None
    if rival_mask.sum() >= 3:
        T_rival, _ = solve_consensus(search_source[rival_mask], search_target[rival_mask], distance)
        if fit and ref.method != "none":
            refined = refine_pose(
                source_voxels, target_voxels, T_rival, voxel_size, distance, search_source[rival_mask], ref, rng
            )
            if not is_far(T_winner, refined.transformation, anchors, distance, config):
                refined.transformation = T_rival  # ICP slid onto the winner: the rival is its own pose
            T_rival = refined.transformation
    far_identity = is_far(T_winner, identity, anchors, distance, config)
    if fit:  # every pose scored on the same random points
        src = random_subset(source_voxels, ref.source_points, rng)
        surface = Surface(random_subset(target_voxels, ref.target_points, rng), ref.normal_neighbors, ref.min_planarity)
        f_win = surface.fit(src, T_winner, fine).fitness
        f_rival = surface.fit(src, T_rival, fine).fitness if T_rival is not None else None
        f_id = surface.fit(src, identity, fine).fitness if far_identity else None
    else:  # not weighed: the fits are NaN, and so is the fitness margin
        f_win, f_id = float("nan"), None
        f_rival = float("nan") if T_rival is not None else None
    n_win, n_rival = int(winner_mask.sum()), int(rival_mask.sum()) if T_rival is not None else 0
    others = [f for f in (f_rival, f_id) if f is not None]
    if not fit:
        fitness_margin = float("nan")
    else:
        fitness_margin = _ratio(f_win, max(others)) if others else float("inf")
    rivalry = Rivalry(
        winner=Hypothesis(T_winner, n_win, f_win),
        runner_up=Hypothesis(T_rival, n_rival, f_rival) if T_rival is not None else None,
        identity_fitness=f_id,
        support_margin=n_win / n_rival if n_rival else float("inf"),
        fitness_margin=fitness_margin,
        min_margin=config.ambiguity.min_margin,
        min_repetition_margin=config.ambiguity.min_repetition_margin,
    )
    if config.ambiguity.min_repetition_margin > 0 and radius is not None:
        rivalry.repetition = translated_rivals(source_voxels, target_voxels, T_winner, radius, config, repetition_rng)
    return rivalry, (rival_mask if T_rival is not None else None)


def structure_mask(points: np.ndarray, k: int, max_planarity: float) -> np.ndarray:
    """Points whose ``k`` nearest neighbours are not a plane (planarity (l2 - l3) / l1 below ``max_planarity``):
    edges, corners, clutter. A translation along a floor or a long wall keeps plane points on their plane, so only
    these points can tell one placement from its translations."""
    if len(points) < k:
        return np.zeros(len(points), dtype=bool)
    vals = neighbourhood_eigenvalues(points, k)  # ascending
    return (vals[:, 1] - vals[:, 0]) < max_planarity * np.maximum(vals[:, 2], 1e-300)


DENSE_HISTOGRAM_CELLS = 2_000_000
"""the largest grid :func:`shift_histogram` counts into (16 MB of counts); larger ones sort their keys"""


def shift_histogram(
    source: np.ndarray,
    target: np.ndarray,
    bin_size: float,
    min_shift: float,
    chunk: int = 65_536,
    top: Optional[int] = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The histogram of the differences ``target[j] - source[i]`` (all pairs) longer than ``min_shift``, in cubic
    bins of ``bin_size``: ``(cells (M, 3) int64, counts (M,))`` of the occupied bins, most votes first, ties in
    lexicographic cell order (the cross-correlation of the two point sets over translations). ``top``: only the
    first ``top`` of that order (the same cells and counts as the full histogram's first ``top``), without sorting
    every occupied bin.

    The pairs are taken about ``chunk`` at a time, one coordinate axis at a time (an outer difference of two
    columns, its bin and its share of the key in place), and only their bins' keys are kept: one int per pair, in a
    grid spanning every possible difference, whose corner is found from the clouds' extents before any pair. A pair
    no longer than ``min_shift`` gets a key past the grid's last cell, so nothing is gathered or compacted. The full
    ``len(source) x len(target)`` table of differences, their bins and copies took 170 MB for 1,500 x 1,500 points.
    The keys are counted into that grid where it has at most :data:`DENSE_HISTOGRAM_CELLS` cells, and sorted
    otherwise."""
    if len(source) == 0 or len(target) == 0:
        return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    (s_lo, s_hi), (t_lo, t_hi) = extent(source), extent(target)
    lo = np.floor((t_lo - s_hi) / bin_size).astype(np.int64) - 1
    span = np.floor((t_hi - s_lo) / bin_size).astype(np.int64) + 2 - lo
    total = float(np.prod(span.astype(np.float64)))
    if total >= 2.0**62:
        raise ValueError(f"shift_histogram: {span.tolist()} bins of {bin_size:g} do not fit 64-bit keys")
    dtype = np.int32 if total < 2**31 - 1 else np.int64
    stride = (int(span[1] * span[2]), int(span[2]), 1)
    short = int(total)  # the key of a pair too short to count: one past the grid
    columns = np.ascontiguousarray(target.T)
    n_t = len(target)
    keys = np.empty(len(source) * n_t, dtype=dtype)
    rows = max(1, chunk // n_t)
    for i in range(0, len(source), rows):
        block = source[i : i + rows]
        out = keys[i * n_t : (i + len(block)) * n_t].reshape(len(block), n_t)
        squared = None
        for axis in range(3):
            d = columns[axis][None, :] - block[:, axis, None]
            squared = d * d if squared is None else squared + d * d
            d /= bin_size
            np.floor(d, out=d)
            d -= lo[axis]
            if stride[axis] != 1:
                d *= stride[axis]
            if axis == 0:
                out[:] = d
            else:
                out += d.astype(dtype)
        out[squared <= min_shift**2] = short
    if total <= DENSE_HISTOGRAM_CELLS:
        counts = np.bincount(keys, minlength=short + 1)[:short]
        keys = np.flatnonzero(counts)
        counts = counts[keys]
    else:
        keys, counts = np.unique(keys[keys != short], return_counts=True)
    if top is not None and top < len(keys):
        # the top counts, and of the bins tied at the last of them the first in key (lexicographic) order
        last = np.partition(counts, len(counts) - top)[len(counts) - top]
        above = np.flatnonzero(counts > last)
        tied = np.flatnonzero(counts == last)[: top - len(above)]
        keep = np.sort(np.concatenate([above, tied]))
        keys, counts = keys[keep], counts[keep]
    order = np.argsort(-counts, kind="stable")
    keys, counts = keys[order].astype(np.int64), counts[order]
    cells = np.stack([keys // (span[1] * span[2]), (keys // span[2]) % span[1], keys % span[2]], axis=1) + lo
    return cells, counts


CELLS_NEAR_A_PEAK = 33
"""bins whose centres are less than 2 bins from a bin's centre, itself included (1 + 6 + 12 + 8), and the 6 at
exactly 2 bins that rounding may put inside: the most peaks :func:`translated_rivals` passes over as "the same
peak, one bin over" per candidate it tries"""


def translated_rivals(
    source: np.ndarray,
    target: np.ndarray,
    T_winner: np.ndarray,
    radius: float,
    config: BufferXConfig,
    rng: np.random.Generator,
) -> Repetition:
    """A check the descriptors cannot fake: does a far *translation* of the winner's placement fit the target's
    structure about as well as the winner? In a corridor of identical doors or a street of identical buildings the
    scan at one door (building) and the scan one door further look alike, so the descriptors agree on the "same
    place" pose, by a wide support margin, and the runner-up search sees no rival: the hypotheses one period off
    are few. The geometry shows the repetition all the same: the whole placement shifted by one period lands
    edges on edges again.

    Both clouds are taken at a coarse voxel (``repetition_voxel_factor`` x ``radius``, the smallest patch radius,
    so that a LiDAR's dense rings near the sensor weigh no more than a far wall) and reduced to their structure
    points (:func:`structure_mask`). Candidate shifts are the peaks of the histogram of differences between the
    moved source's structure points and the target's (their cross-correlation over translations, bins of 2 coarse
    voxels), at least ``repetition_min_shift`` x ``radius`` from the winner; each is settled by a few steps of
    rigid ICP of the ``repetition_points`` structure points drawn for the histogram and scored by the structure
    fitness of all of them (within 1.5 coarse voxels). A candidate that places far too few points within ICP's
    reach to come near the bar (``repetition_settle_factor``) is not settled, so the reported margin is exact where
    it is near the threshold and may be larger (or inf) where a repetition is out of the question. Only the
    source's structure points that the winner lays onto the target count (``repetition_overlap_only``): a partial
    overlap is no repetition. All inputs in one frame (``T_winner`` maps ``source`` into ``target``'s); no shift
    (margin inf) when either cloud has fewer structure points than ``repetition_neighbors``."""
    a = config.ambiguity
    voxel = a.repetition_voxel_factor * radius
    src, tgt = voxel_down(source, voxel, voxel_order=True), voxel_down(target, voxel, voxel_order=True)
    k = a.repetition_neighbors
    none = Repetition(None, 0.0, 0.0, voxel)
    if len(src) < k or len(tgt) < k:
        return none
    S = transform_points(T_winner, src[structure_mask(src, k, a.repetition_max_planarity)])
    Q = tgt[structure_mask(tgt, k, a.repetition_max_planarity)]
    if len(S) < k or len(Q) < k:
        return none
    reach = 1.5 * voxel
    target_surface = Surface(tgt, 1, 0.0)
    if a.repetition_overlap_only:
        S = S[target_surface.nearest(S)[1] < reach]  # the part of the source the winner overlaps
        if len(S) < k:
            return none
    index = Surface(Q, 1, 0.0)
    n = a.repetition_points
    ds, dq = random_subset(S, n, rng), random_subset(Q, n, rng)

    def settle(G: np.ndarray) -> tuple[np.ndarray, float]:
        """A few steps of rigid point-to-point ICP of the structure points (the ``repetition_points`` drawn for the
        histogram) onto the target's from ``G``, then the fitness of all of them: a placement one period off is
        not an exact translation of the winner (the platform tilts), and the winner gets the same steps so that
        neither is favoured."""
        for _ in range(a.repetition_icp_steps):
            moved = transform_points(G, ds)
            idx, d = index.nearest(moved)
            near = d < 2 * reach
            if near.sum() < 3:
                break
            G = kabsch(moved[near], Q[idx[near]]) @ G
        return G, float((index.nearest(transform_points(G, S))[1] < reach).mean())

    min_shift = a.repetition_min_shift * radius
    _, winner = settle(np.eye(4))
    bin_ = 2.0 * voxel
    # every bin the loop below can reach before it has tried repetition_candidates peaks
    cells, _ = shift_histogram(ds, dq, bin_, min_shift, top=a.repetition_candidates * CELLS_NEAR_A_PEAK)
    bar = winner / a.min_repetition_margin  # the structure fitness a rival needs to refuse the winner
    few_s, few_q = random_subset(ds, a.repetition_turn_points, rng), random_subset(dq, a.repetition_turn_points, rng)

    def within_reach(G0: np.ndarray) -> float:
        """The share of a few structure points that ``G0`` places within ICP's reach of the target's structure."""
        return float(np.mean(index.nearest(transform_points(G0, few_s))[1] < 2 * reach))

    tried: list[np.ndarray] = []
    best, best_shift, best_turn, best_axis = 0.0, None, 0.0, None
    for cell in cells:
        if len(tried) >= a.repetition_candidates:
            break
        D = (cell + 0.5) * bin_
        if any(np.linalg.norm(D - t) < 2 * bin_ for t in tried):
            continue  # the same peak, one bin over
        tried.append(D)
        G0 = make_transform(None, D)
        if a.repetition_settle_factor and within_reach(G0) < bar / a.repetition_settle_factor:
            continue  # far too little of it within ICP's reach to come near the bar: not settled
        G, f = settle(G0)
        shift = np.median(transform_points(G, S) - S, axis=0)
        if np.linalg.norm(shift) <= min_shift:
            continue  # ICP slid back onto the winner
        if f > best:
            best, best_shift = f, shift
    if a.repetition_turns:
        # the winner turned about the vertical through the overlap's centre, then shifted to its best overlap: the
        # peaks of the same histogram for the turned points (all shifts), settled like the translations where enough
        # of the turned points are within ICP's reach of the target's structure to matter
        centre = S.mean(axis=0)
        placed = transform_points(T_winner, src)  # the winner's overlap, every coarse point: the object's axes
        overlap = placed[target_surface.nearest(placed)[1] < reach] if a.repetition_turn_axes != "vertical" else S
        for axis, deg in turns(overlap if len(overlap) >= k else S, a.repetition_turn_axes):
            R = rotation_about(axis, np.radians(deg))
            turn = make_transform(R, centre - R @ centre)
            peaks, _ = shift_histogram(
                transform_points(turn, few_s), few_q, bin_, 0.0, top=a.repetition_turn_candidates
            )
            for cell in peaks:
                G0 = make_transform(None, (cell + 0.5) * bin_) @ turn
                if within_reach(G0) < bar:
                    continue  # too little of it within ICP's reach to come near the winner's fit: not settled
                G, f = settle(G0)
                if rotation_angle(G[:3, :3]) <= a.far_angle_deg:
                    continue  # ICP turned back onto the winner
                if f > best:
                    best, best_shift, best_turn = f, np.median(transform_points(G, S) - S, axis=0), deg
                    best_axis = axis
    return Repetition(best_shift, winner, best, voxel, best_turn, best_axis if best_turn else None)


def turns(points: np.ndarray, which: str) -> list[tuple[np.ndarray, float]]:
    """The turns (axis, degrees) the repetition check weighs the winner under: 90, 180 and 270 deg about the
    target's z axis (a LiDAR's or an upright camera's vertical: a rectangular room, a square hall) and, for
    ``'principal'``, 180 deg about each principal axis of ``points`` (the part of the source the winner overlaps, at
    the check's coarse voxel): an object seen from all sides, laid on its other side (a plank flipped about its
    normal, a box about its length), whatever way up it lies."""
    z = np.array([0.0, 0.0, 1.0])
    out = [(z, deg) for deg in (90.0, 180.0, 270.0)]
    if which == "vertical":
        return out
    if which != "principal":
        raise ValueError(f"repetition_turn_axes must be 'vertical' or 'principal', got {which!r}")
    _, vectors = np.linalg.eigh(np.cov(np.asarray(points, dtype=np.float64).T))
    # an axis within 5 deg of z is the vertical's half turn, already weighed
    return out + [(v / np.linalg.norm(v), 180.0) for v in vectors.T if abs(float(v @ z)) < np.cos(np.radians(5.0))]


def _ratio(a: float, b: float) -> float:
    if b > 0:
        return a / b
    return float("inf") if a > 0 else 1.0


def identity_in_centred_frames(source_mean: np.ndarray, target_mean: np.ndarray) -> np.ndarray:
    """The caller's identity (x_t = x_s) between the centred frames: x_t' = x_s' + mu_s - mu_t."""
    return make_transform(None, source_mean - target_mean)
