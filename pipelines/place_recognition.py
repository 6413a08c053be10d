"""Place recognition: one descriptor per keyframe, nearest keyframes of a map by descriptor distance.

Two describers, one interface (``describe(points) -> array``, ``distances(queries, database) -> (Q, M)``):

* :class:`BufferXPlaceDescriptor`: what registration computes anyway. BUFFER-X's geometric bootstrapping picks
  the voxel size, the patch radius and the gravity test for the scan; the patch embedder (Mini-SpinNet)
  describes patches around farthest-point-sampled keypoints at one scale; the patch descriptors are laid out on
  a polar grid about the sensor (mean descriptor per ring x sector) and two grids are compared at the best
  sector shift, as Scan Context compares its columns. Each patch descriptor is invariant to rotation about its
  patch axis (gravity for LiDAR), so the place descriptor is invariant to yaw to within a sector. Each
  session's mean descriptor per ring is subtracted (:meth:`BufferXPlaceDescriptor.session_normalize`) before the
  distances. ``sectors=0`` pools order-free instead (normalized mean, second-order moment, mean per ring:
  invariant to any rotation, for handheld scans).
* :class:`ScanContext` (Kim & Kamal, IROS 2018): the maximum height per ring x sector bin of a bird's-eye
  polar grid; candidates by the ring key (yaw-invariant mean per ring), distance by the best column shift.
  No learning, no training data; the usual LiDAR baseline.

:func:`describe_scans` caches descriptors on disk keyed by the scan's bytes and the describer's settings,
so a long run that stops resumes without recomputing them. :func:`retrieve` is a numpy top-k over the whole
database (every keyframe of every session considered); at the sizes measured here (10^3 keyframes) a
brute-force distance matrix costs milliseconds, a vector index (FAISS) pays off from ~10^5 keyframes on.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal, Optional, Protocol, Sequence, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from bufferx_o3d.io import as_points
from bufferx_o3d.sampling import random_subset as random_subset_of
from bufferx_o3d.validation import MIN_POINTS


class PlaceDescriber(Protocol):
    """What :func:`retrieve` and :func:`describe_scans` need from a place descriptor."""

    name: str

    def describe(self, points: Any) -> np.ndarray: ...

    def distances(self, queries: np.ndarray, database: np.ndarray) -> np.ndarray: ...

    def session_normalize(self, descriptors: np.ndarray) -> np.ndarray: ...

    def for_reference(self, scan: Any) -> "PlaceDescriber": ...

    def cache_key(self) -> str: ...


# ------------------------------------------------------------------------------------------------ Scan Context
class ScanContextConfig(BaseModel):
    """Scan Context's grid (the paper's 20 rings x 60 sectors, 80 m) and its ring-key pre-selection."""

    model_config = ConfigDict(extra="forbid")

    rings: int = Field(20, ge=2)
    sectors: int = Field(60, ge=4)
    max_range: float = Field(80.0, gt=0, description="metres; points farther away are left out")
    sensor_height: float = Field(2.0, description="added to z so that bins above the ground are positive")
    ring_key_candidates: int = Field(10, ge=1, description="database entries the ring key passes to the full distance")


class ScanContext:
    """Scan Context descriptors ``(rings, sectors)`` and their column-shift distance, in numpy."""

    name = "scan_context"

    def __init__(self, config: Optional[ScanContextConfig] = None):
        self.config = config or ScanContextConfig()

    def cache_key(self) -> str:
        return f"{self.name}-{_digest(self.config.model_dump_json())}"

    def describe(self, points: Any) -> np.ndarray:
        """The max-height polar grid of a scan in its sensor frame (z up)."""
        cfg = self.config
        pts = as_points(points, "scan", 1)
        r = np.hypot(pts[:, 0], pts[:, 1])
        keep = (r < cfg.max_range) & (r > 0)
        pts, r = pts[keep], r[keep]
        theta = np.mod(np.arctan2(pts[:, 1], pts[:, 0]), 2 * np.pi)
        ring = np.minimum((r / cfg.max_range * cfg.rings).astype(np.int64), cfg.rings - 1)
        sector = np.minimum((theta / (2 * np.pi) * cfg.sectors).astype(np.int64), cfg.sectors - 1)
        grid = np.zeros(cfg.rings * cfg.sectors)
        np.maximum.at(grid, ring * cfg.sectors + sector, np.maximum(pts[:, 2] + cfg.sensor_height, 0.0))
        return grid.reshape(cfg.rings, cfg.sectors)

    def session_normalize(self, descriptors: np.ndarray) -> np.ndarray:
        """Scan Context compares raw grids: unchanged."""
        return np.asarray(descriptors)

    def for_reference(self, scan: Any) -> "ScanContext":
        """Scan Context's grid is fixed in metres: unchanged."""
        return self

    @staticmethod
    def ring_key(descriptors: np.ndarray) -> np.ndarray:
        """The yaw-invariant key: each ring's mean over its sectors, ``(..., rings)``."""
        return np.asarray(descriptors).mean(axis=-1)

    def shift_distance(self, query: np.ndarray, database: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Scan Context distance of one query ``(R, S)`` to each of ``(M, R, S)``: one minus the mean cosine
        similarity of the non-empty column pairs, at the best of all column shifts; and that shift (sectors)."""
        q = np.asarray(query, dtype=np.float64)
        db = np.asarray(database, dtype=np.float64)
        S = q.shape[1]
        shifted = np.stack([np.roll(q, s, axis=1) for s in range(S)])  # (S, R, S): the query yawed by s sectors
        qn = np.linalg.norm(shifted, axis=1)  # (S, S) column norms
        dn = np.linalg.norm(db, axis=1)  # (M, S)
        dots = np.einsum("arc,mrc->mac", shifted, db)  # (M, shifts, columns)
        both = (qn[None] > 0) & (dn[:, None] > 0)
        cos = np.where(both, dots / np.maximum(qn[None] * dn[:, None], 1e-12), 0.0)
        count = both.sum(axis=2)
        sim = np.where(count > 0, cos.sum(axis=2) / np.maximum(count, 1), 0.0)  # (M, shifts)
        best = sim.argmax(axis=1)
        return 1.0 - sim[np.arange(len(db)), best], best

    def distances(self, queries: np.ndarray, database: np.ndarray) -> np.ndarray:
        """``(Q, M)`` Scan Context distances; entries outside a query's ring-key candidates are ``inf``."""
        queries, database = np.asarray(queries), np.asarray(database)
        out = np.full((len(queries), len(database)), np.inf)
        if len(database) == 0:
            return out
        keys_q, keys_db = self.ring_key(queries), self.ring_key(database)
        n = min(self.config.ring_key_candidates, len(database))
        for a, q in enumerate(queries):
            d = np.linalg.norm(keys_db - keys_q[a], axis=1)
            near = np.argpartition(d, n - 1)[:n]
            out[a, near] = self.shift_distance(q, database[near])[0]
        return out


# ------------------------------------------------------------------------------------------------- BUFFER-X
class BufferXPlaceConfig(BaseModel):
    """How many patches describe a place, at which of BUFFER-X's scales."""

    model_config = ConfigDict(extra="forbid")

    scale: Literal["global", "middle", "local"] = Field("middle", description="the 'fast' preset's scale")
    num_keypoints: int = Field(256, ge=8, description="farthest-point-sampled patches per keyframe")
    max_points: int = Field(40_000, ge=100, description="points drawn from a scan before bootstrapping")
    radius: Optional[float] = Field(
        None, gt=0, description="patch radius in metres; default: bootstrapped per scan at ``scale``"
    )
    sectors: int = Field(
        16,
        ge=0,
        description="grid layout: mean patch descriptor per ring x sector of azimuth about the sensor, compared at the "
        "best sector shift (yaw-invariant for gravity-aligned scans); 0: the order-free pooling (mean, second-order "
        "moment, mean per ring; invariant to any rotation, for handheld scans)",
    )
    second_order: bool = Field(True, description="sectors=0: append the second-order moment to the mean")
    rings: int = Field(
        16,
        ge=0,
        description="rings of distance from the sensor (grid layout: at least 1; sectors=0: 0 leaves them out)",
    )
    ring_width: float = Field(2.0, gt=0, description="ring width in patch radii")
    centre: bool = Field(True, description="subtract each session's mean descriptor (see ``session_normalize``)")
    weights: str = Field(
        "sim3dmatch",
        description="the patch network of the default describer (a bundled name or a checkpoint file). The "
        "descriptor was tuned with sim3dmatch; with the all-sensors registration default, a scan turned by 137 deg "
        "lay at 0.38 where a scan 15 m on lay at 0.70 (tuning seed 3), half the margin sim3dmatch gives",
    )
    seed: int = 0


class BufferXPlaceDescriptor:
    """A yaw-invariant place descriptor (LiDAR; with ``sectors=0`` rotation-invariant, for handheld scans) from
    BUFFER-X patch descriptors.

    ``registrar``: a :class:`bufferx_o3d.BufferX` (its network, device and bootstrapping settings are used);
    by default the 'fast' preset with ``config.weights`` on the CPU.
    """

    name = "bufferx"

    def __init__(self, config: Optional[BufferXPlaceConfig] = None, registrar: Optional[Any] = None):
        from bufferx_o3d import BufferX, BufferXConfig

        self.config = config or BufferXPlaceConfig()
        if registrar is None:
            base = BufferXConfig.preset("fast")
            patch = base.patch.model_copy(update={"num_keypoints": self.config.num_keypoints})
            registrar = BufferX(base.model_copy(update={"patch": patch}), device="cpu", weights=self.config.weights)
        self.registrar = registrar

    def cache_key(self) -> str:
        weights = sum(float(p.detach().float().abs().sum()) for p in self.registrar.net.parameters())
        settings = {
            "place": self.config.model_dump(),
            "boot": self.registrar.config.bootstrapping.model_dump(),
            "patch": self.registrar.config.patch.model_dump(),
            "weights": round(weights, 3),
        }
        return f"{self.name}-{_digest(json.dumps(settings, sort_keys=True, default=str))}"

    def for_reference(self, scan: Any) -> "BufferXPlaceDescriptor":
        """This describer with its patch radius fixed to the one bootstrapped on ``scan`` (when not set already):
        every keyframe of every session is then described at the same scale in metres, whatever its sensor's
        density (per-scan radii differ between a VLP-16 and an OS0-128 scan of the same street)."""
        if self.config.radius is not None:
            return self
        from bufferx_o3d.bootstrapping import estimate

        pts = as_points(scan, "reference scan", MIN_POINTS)
        rng = np.random.default_rng(self.config.seed)
        pts = random_subset_of(pts, self.config.max_points, rng)
        centred = pts - pts.mean(axis=0)
        radius = float(estimate(centred, centred, self.registrar.config.bootstrapping, rng).radii[self.config.scale])
        return BufferXPlaceDescriptor(self.config.model_copy(update={"radius": radius}), self.registrar)

    def patch_descriptors(self, points: Any) -> tuple[np.ndarray, np.ndarray]:
        """The ``(K, D)`` unit patch descriptors of one scan (bootstrapping, FPS keypoints, the patch embedder) and
        each keypoint's position relative to the sensor in patch radii: ``(K, 2)`` horizontal when the scan is
        gravity-aligned, ``(K, 3)`` from the centroid otherwise."""
        from bufferx_o3d.bootstrapping import estimate
        from bufferx_o3d.pipeline import check_geometry, sensor_viewpoint
        from bufferx_o3d.sampling import RadiusIndex

        cfg = self.config
        pts = as_points(points, "scan", MIN_POINTS)
        check_geometry(pts, "scan")
        rng = np.random.default_rng(cfg.seed)
        pts = random_subset_of(pts, cfg.max_points, rng)
        mu = pts.mean(axis=0)
        centred = pts - mu
        # a fixed radius (for_reference) needs no radius estimate: the voxel size and the gravity test only
        boot = estimate(centred, centred, self.registrar.config.bootstrapping, rng, radii=cfg.radius is None)
        down = boot.larger_voxelized  # estimate voxelizes the (one) cloud for its radii and keeps it
        radius = float(cfg.radius or boot.radii[cfg.scale])
        patches = self.registrar.sample_patches(
            down, radius, rng, boot.gravity_aligned, sensor_viewpoint(centred, mu), RadiusIndex(down, radius)
        )
        desc = self.registrar.describe(patches)[0].float().cpu().numpy().astype(np.float64)
        where = (patches.keypoints + mu)[:, :2] if boot.gravity_aligned else patches.keypoints
        return desc / np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12), where / radius

    def pool(self, desc: np.ndarray, where: np.ndarray) -> np.ndarray:
        """Patch descriptors ``(K, D)`` of keypoints at ``where`` (patch radii from the sensor) into one vector.

        Grid layout (``sectors > 0``): the mean descriptor of the patches in each ring x sector bin, flattened
        ``(rings * sectors * D,)``, zero where a bin is empty; :meth:`distances` compares grids at the best
        rotation by whole sectors. Otherwise one unit vector: the normalized mean, the second-order moment and
        the mean per ring."""
        cfg = self.config
        ranges = np.linalg.norm(where, axis=1)
        ring = np.minimum((ranges / cfg.ring_width).astype(int), max(cfg.rings, 1) - 1)
        if cfg.sectors:
            azimuth = np.mod(np.arctan2(where[:, 1], where[:, 0]), 2 * np.pi)
            sector = np.minimum((azimuth / (2 * np.pi) * cfg.sectors).astype(int), cfg.sectors - 1)
            rings = max(cfg.rings, 1)
            cell = ring * cfg.sectors + sector
            grid = np.zeros((rings * cfg.sectors, desc.shape[1]))
            count = np.bincount(cell, minlength=len(grid)).astype(float)
            np.add.at(grid, cell, desc)
            grid /= np.maximum(count, 1)[:, None]
            return grid.ravel()
        mean = desc.mean(axis=0)
        parts = [mean / max(np.linalg.norm(mean), 1e-12)]
        if cfg.second_order:
            moment = desc.T @ desc / len(desc)
            upper = moment[np.triu_indices(desc.shape[1])]
            upper = np.sign(upper) * np.sqrt(np.abs(upper))
            parts.append(upper / max(np.linalg.norm(upper), 1e-12))
        if cfg.rings:
            per_ring = np.zeros((cfg.rings, desc.shape[1]))
            for r in np.unique(ring):
                per_ring[r] = desc[ring == r].mean(axis=0)
            per_ring = per_ring.ravel()
            parts.append(per_ring / max(np.linalg.norm(per_ring), 1e-12))
        out = np.concatenate(parts)
        return out / np.linalg.norm(out)

    def describe(self, points: Any) -> np.ndarray:
        return self.pool(*self.patch_descriptors(points))

    def _grid(self, descriptors: np.ndarray) -> np.ndarray:
        """Flattened grid descriptors as ``(N, rings, sectors, D)``."""
        d = np.atleast_2d(np.asarray(descriptors, float))
        return d.reshape(len(d), max(self.config.rings, 1), self.config.sectors, -1)

    def session_normalize(self, descriptors: np.ndarray) -> np.ndarray:
        """What all keyframes of one session share (ground, facades, the sensor's sampling pattern) taken out (when
        ``centre``), so that neither a sensor's bias nor a few 'hub' keyframes dominate the distances between
        sessions of different sensors. Grid layout: the session's mean descriptor per ring (over its keyframes and
        all sectors, so still yaw-invariant) is subtracted from every bin of that ring; otherwise the session's
        mean descriptor is subtracted and each renormalized."""
        d = np.atleast_2d(np.asarray(descriptors, float))
        if not self.config.centre or len(d) < 2:
            return d
        if self.config.sectors:
            g = self._grid(d)
            return (g - g.mean(axis=(0, 2), keepdims=True)).reshape(len(d), -1)
        d = d - d.mean(axis=0)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)

    def distances(self, queries: np.ndarray, database: np.ndarray) -> np.ndarray:
        """``(Q, M)`` cosine distances; grid layout: the smallest over all rotations of the query by whole sectors."""
        q, db = np.atleast_2d(np.asarray(queries, float)), np.atleast_2d(np.asarray(database, float))
        if len(db) == 0:
            return np.zeros((len(q), 0))
        db = db / np.maximum(np.linalg.norm(db, axis=1, keepdims=True), 1e-12)
        if not self.config.sectors:
            q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
            return 1.0 - q @ db.T
        grid = self._grid(q)
        best = np.full((len(q), len(db)), np.inf)
        for shift in range(self.config.sectors):
            turned = np.roll(grid, shift, axis=2).reshape(len(q), -1)
            turned = turned / np.maximum(np.linalg.norm(turned, axis=1, keepdims=True), 1e-12)
            best = np.minimum(best, 1.0 - turned @ db.T)
        return best


# ------------------------------------------------------------------------------------------------- shared
def make_place_describer(name: str, registrar: Optional[Any] = None) -> PlaceDescriber:
    """``'bufferx'`` (:class:`BufferXPlaceDescriptor`) or ``'scan_context'`` (:class:`ScanContext`)."""
    if name == "bufferx":
        return BufferXPlaceDescriptor(registrar=registrar)
    if name == "scan_context":
        return ScanContext()
    raise ValueError(f"unknown place descriptor {name!r}; choose 'bufferx' or 'scan_context'")


def describe_scans(describer: PlaceDescriber, scans: Sequence[Any], cache: Union[str, Path, None] = None) -> np.ndarray:
    """One descriptor per scan, stacked; with ``cache``, each is stored in that folder as ``.npy`` under a key
    made of the scan's bytes and the describer's settings, and read back instead of recomputed."""
    folder = Path(cache) if cache is not None else None
    if folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
    key = describer.cache_key() if folder is not None else ""
    out = []
    for k, scan in enumerate(scans):
        pts = as_points(scan, f"scan {k}", 1)
        path = folder / f"{key}-{_digest(np.ascontiguousarray(pts).tobytes())}.npy" if folder is not None else None
        if path is not None and path.is_file():
            try:
                out.append(np.load(path))
                continue
            except (OSError, ValueError):
                pass  # a partly written cache entry: recompute it
        d = describer.describe(pts)
        if path is not None:
            tmp = path.with_suffix(".tmp.npy")
            np.save(tmp, d)
            tmp.replace(path)
        out.append(d)
    return np.stack(out) if out else np.zeros((0,))


def retrieve(
    describer: PlaceDescriber, queries: np.ndarray, database: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest database entries of each query, nearest first: ``(indices, distances)``, both ``(Q, k)``
    (``k`` capped at the database size; Scan Context's entries beyond its ring-key candidates are ``inf``)."""
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    d = describer.distances(queries, database)
    k = min(k, d.shape[1])
    if k == 0:
        return np.zeros((len(d), 0), int), np.zeros((len(d), 0))
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return idx, np.take_along_axis(d, idx, axis=1)


def _digest(text: Union[str, bytes]) -> str:
    data = text.encode() if isinstance(text, str) else text
    return hashlib.sha1(data).hexdigest()[:16]
