"""The common measurement model of all range sensors: cast rays, keep valid returns, add noise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..raycast import RayCaster


def check_pose(T: np.ndarray, name: str = "pose") -> np.ndarray:
    """Validate a 4x4 rigid transform and return it as float64."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 matrix, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError(f"{name}: contains NaN or inf")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: the rotation block is not a rotation matrix")
    return T


@dataclass(frozen=True)
class RangeSensor:
    """A range sensor with a beam pattern in its own frame and a range-dependent noise model.

    Subclasses give :meth:`ray_directions` (unit vectors, sensor frame) and may change
    :meth:`measured_range` (what the noise model is a function of: depth for cameras, range for
    LiDARs), :meth:`range_sigma` and :meth:`extra_valid`. Returns at grazing incidence
    (|cos| < ``grazing_cos``) are dropped with a probability growing to one at 90 degrees, and any
    return is lost with probability ``dropout``.
    """

    name: str
    min_range: float
    max_range: float
    sigma: float = 0.01
    grazing_cos: float = 0.15
    dropout: float = 0.0
    incidence_gain: float = 0.0  # noise grows by (1 + gain * tan(incidence)), clipped at 3x

    def ray_directions(self, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError(f"{type(self).__name__} must define its beam pattern")

    def measured_range(self, directions: np.ndarray, t: np.ndarray) -> np.ndarray:
        return t

    def range_sigma(self, r: np.ndarray) -> np.ndarray:
        return np.full_like(r, self.sigma)

    def extra_valid(self, caster: RayCaster, T: np.ndarray, hits_world: np.ndarray) -> np.ndarray:
        return np.ones(len(hits_world), dtype=bool)

    def measure(
        self, caster: RayCaster, T_world_sensor: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """One scan from pose ``T_world_sensor``: the indices of the rays that returned (into
        :meth:`ray_directions`) and their ``(N, 3)`` float64 points in the sensor frame."""
        T = check_pose(T_world_sensor, "T_world_sensor")
        d = self.ray_directions(rng)
        dw = d @ T[:3, :3].T
        t, normals = caster.cast(T[:3, 3], dw)
        idx = np.flatnonzero(np.isfinite(t))
        r = self.measured_range(d[idx], t[idx])
        cos = np.abs(np.einsum("ij,ij->i", normals[idx], dw[idx]))
        p_keep = np.clip(cos / self.grazing_cos, 0.0, 1.0) * (1.0 - self.dropout)
        keep = (r >= self.min_range) & (r <= self.max_range) & (rng.random(len(idx)) < p_keep)
        idx, r, cos = idx[keep], r[keep], cos[keep]
        if len(idx):
            keep = self.extra_valid(caster, T, T[:3, 3] + dw[idx] * t[idx, None])
            idx, r, cos = idx[keep], r[keep], cos[keep]
        sig = self.range_sigma(r)
        if self.incidence_gain:
            tan = np.sqrt(np.maximum(1.0 - cos**2, 0.0)) / np.maximum(cos, 1e-3)
            sig = sig * np.minimum(1.0 + self.incidence_gain * tan, 3.0)
        r_noisy = r + sig * rng.standard_normal(len(r))
        t_noisy = t[idx] * np.maximum(r_noisy, 1e-3) / np.maximum(r, 1e-9)
        return idx, d[idx] * t_noisy[:, None]

    def scan(self, caster: RayCaster, T_world_sensor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One scan from pose ``T_world_sensor``: an ``(N, 3)`` float64 array in the sensor frame."""
        return self.measure(caster, T_world_sensor, rng)[1]

    def describe(self) -> dict:
        """A JSON-ready summary (for manifests)."""
        return {
            "name": self.name,
            "type": type(self).__name__,
            "min_range_m": self.min_range,
            "max_range_m": self.max_range,
        }
