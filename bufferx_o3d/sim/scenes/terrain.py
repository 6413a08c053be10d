"""Ground surfaces: smooth random height fields (analytic, so platforms can follow them) and their meshes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..mesh import MeshBuilder


@dataclass(frozen=True)
class HeightField:
    """z(x, y) = sum_k a_k sin(2 pi (d_k . xy) / lambda_k + phi_k); zero amplitude gives a flat plane."""

    amplitudes: np.ndarray
    wavelengths: np.ndarray
    directions: np.ndarray  # (K, 2) unit vectors
    phases: np.ndarray

    @classmethod
    def random(
        cls, rng: np.random.Generator, amplitude: float, wavelength: tuple[float, float], terms: int = 6
    ) -> "HeightField":
        """A field whose standard deviation is about ``amplitude`` metres."""
        ang = rng.uniform(0, 2 * np.pi, terms)
        amp = rng.uniform(0.3, 1.0, terms)
        amp *= amplitude / np.sqrt(np.sum(amp**2) / 2)
        return cls(
            amp,
            rng.uniform(*wavelength, terms),
            np.stack([np.cos(ang), np.sin(ang)], axis=1),
            rng.uniform(0, 2 * np.pi, terms),
        )

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        arg = 2 * np.pi * (xy @ self.directions.T) / self.wavelengths[None] + self.phases[None]
        return (np.sin(arg) * self.amplitudes[None]).sum(axis=1)

    def add_mesh(self, b: MeshBuilder, lo: np.ndarray, hi: np.ndarray, cell: float, offset: float = 0.0) -> None:
        """Triangulate the field over the rectangle ``lo``-``hi`` with ``cell``-metre squares."""
        add_surface_mesh(b, self, lo, hi, cell, offset)


def add_surface_mesh(b: MeshBuilder, height, lo: np.ndarray, hi: np.ndarray, cell: float, offset: float = 0.0) -> None:
    """Triangulate ``z = height(xy) + offset`` over the rectangle ``lo``-``hi`` with ``cell``-metre squares."""
    nx = max(2, int(np.ceil((hi[0] - lo[0]) / cell)) + 1)
    ny = max(2, int(np.ceil((hi[1] - lo[1]) / cell)) + 1)
    X, Y = np.meshgrid(np.linspace(lo[0], hi[0], nx), np.linspace(lo[1], hi[1], ny), indexing="ij")
    xy = np.stack([X.ravel(), Y.ravel()], axis=1)
    v = np.concatenate([xy, (height(xy) + offset)[:, None]], axis=1)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(ny - 1), indexing="ij")
    a = (i * ny + j).ravel()
    tri = np.concatenate([np.stack([a, a + ny, a + 1], 1), np.stack([a + 1, a + ny, a + ny + 1], 1)])
    b.add(v, tri)


def flat() -> HeightField:
    """The plane z = 0."""
    return HeightField(np.zeros(1), np.ones(1), np.array([[1.0, 0.0]]), np.zeros(1))
