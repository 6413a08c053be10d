"""What every procedural scene provides: a mesh, where a platform may go, and a description."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..mesh import SceneMesh


class PlacementError(ValueError):
    """A scene has no room for the platform or path asked for (the generator then tries another scene)."""


@dataclass
class FreeSpace:
    """A 2-D occupancy grid over the ground plane: True where a sensor platform may stand."""

    origin: np.ndarray  # (2,) world xy of cell (0, 0)'s corner
    resolution: float
    free: np.ndarray  # (nx, ny) bool

    @classmethod
    def empty(cls, lo: np.ndarray, hi: np.ndarray, resolution: float = 0.05) -> "FreeSpace":
        shape = np.maximum(np.ceil((np.asarray(hi) - np.asarray(lo)) / resolution).astype(int), 1)
        return cls(np.asarray(lo, dtype=np.float64), resolution, np.zeros(tuple(shape), dtype=bool))

    def _cells(self, lo, hi) -> tuple[slice, slice]:
        a = np.floor((np.asarray(lo, dtype=np.float64) - self.origin) / self.resolution).astype(int)
        b = np.ceil((np.asarray(hi, dtype=np.float64) - self.origin) / self.resolution).astype(int)
        a = np.clip(a, 0, self.free.shape)
        b = np.clip(b, 0, self.free.shape)
        return slice(a[0], b[0]), slice(a[1], b[1])

    def mark(self, lo, hi, free: bool) -> None:
        """Set the axis-aligned rectangle ``lo``-``hi`` (xy) free or blocked."""
        self.free[self._cells(lo, hi)] = free

    def eroded(self, clearance: float) -> "FreeSpace":
        """Free cells at least ``clearance`` metres from any blocked cell (square metric)."""
        k = int(np.ceil(clearance / self.resolution))
        grid = self.free.copy()
        for _ in range(k):
            g = grid.copy()
            g[1:, :] &= grid[:-1, :]
            g[:-1, :] &= grid[1:, :]
            g[:, 1:] &= grid[:, :-1]
            g[:, :-1] &= grid[:, 1:]
            g[0, :] = g[-1, :] = False
            g[:, 0] = g[:, -1] = False
            grid = g
        return FreeSpace(self.origin.copy(), self.resolution, grid)

    def is_free(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        ij = np.floor((xy - self.origin) / self.resolution).astype(int)
        inside = (ij >= 0).all(axis=1) & (ij[:, 0] < self.free.shape[0]) & (ij[:, 1] < self.free.shape[1])
        out = np.zeros(len(xy), dtype=bool)
        out[inside] = self.free[ij[inside, 0], ij[inside, 1]]
        return out

    def segment_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        n = max(2, int(np.ceil(np.linalg.norm(np.asarray(b) - np.asarray(a)) / (self.resolution / 2))))
        s = np.linspace(0.0, 1.0, n)[:, None]
        return bool(self.is_free(np.asarray(a) * (1 - s) + np.asarray(b) * s).all())

    def sample(self, rng: np.random.Generator, n: int = 1) -> np.ndarray:
        """``n`` uniformly random free positions (xy)."""
        idx = np.flatnonzero(self.free.ravel())
        if idx.size == 0:
            raise PlacementError("the scene has no free space for a sensor platform")
        pick = idx[rng.integers(0, idx.size, n)]
        ij = np.stack(np.unravel_index(pick, self.free.shape), axis=1)
        return self.origin + (ij + rng.random((n, 2))) * self.resolution


@dataclass
class RoadGraph:
    """A road (or path) network: node positions (xy) and undirected edges; vehicles keep ``lane_offset``
    metres to the right of the centre line."""

    nodes: np.ndarray
    edges: list[tuple[int, int]]
    lane_offset: float = 0.0

    def neighbours(self, i: int) -> list[int]:
        return sorted({b for a, b in self.edges if a == i} | {a for a, b in self.edges if b == i})


@dataclass
class Scene:
    """A procedural scene: the mesh in world coordinates (z up) and where sensors can be placed.

    ``free`` marks the ground positions a handheld/robot platform may occupy; ``roads`` is the network
    vehicles drive on; ``ground`` gives the ground height under a position;
    ``landmarks`` are points (furniture centres, facades) that handheld cameras look at.
    """

    kind: str
    mesh: SceneMesh
    free: FreeSpace | None = None
    roads: RoadGraph | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    ground: Any = None  # callable xy (N, 2) -> z (N,), None for a flat floor at z = 0
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # points worth looking at

    def ground_height(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.zeros(len(xy)) if self.ground is None else np.asarray(self.ground(xy), dtype=np.float64)
