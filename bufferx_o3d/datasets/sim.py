"""Simulated mirrors of the benchmark datasets: pairs made by :func:`bufferx_o3d.sim.generate_pairs`.

The simulator is imported on first use, so the rest of the benchmark works without it. Pairs are generated once,
in the process that asks for them; calibration pairs (for the oracle sweep) come from another seed, so they never
coincide with test pairs. When a preset's criteria ask for the 3DMatch RMSE, each pair's information matrix is
built from the source points that have a target point within ``2.5`` median point spacings under ``T_gt``.
"""

from __future__ import annotations

import threading
from typing import Any, Optional

import numpy as np

from bufferx_o3d.datasets.base import PairDataset, RegistrationPair, as_criteria
from bufferx_o3d.io import as_points, to_open3d
from bufferx_o3d.metrics import SuccessCriteria, compute_information_matrix
from bufferx_o3d.transforms import as_transform, transform_points

CALIBRATION_SEED_OFFSET = 1_000_003
"""Calibration pairs use ``seed + CALIBRATION_SEED_OFFSET``."""


def overlap_information_matrix(source: np.ndarray, target: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """Information matrix (target frame) of the source points lying on the target under ``T_gt``."""
    moved = transform_points(T_gt, source)
    tgt = to_open3d(target)
    spacing = float(np.median(np.asarray(tgt.compute_nearest_neighbor_distance())))
    dist = np.asarray(to_open3d(moved).compute_point_cloud_distance(tgt))
    near = moved[dist <= 2.5 * max(spacing, 1e-9)]
    if len(near) < 3:
        raise ValueError("the pair has fewer than 3 overlapping points; no information matrix")
    return compute_information_matrix(near)


class SimDataset(PairDataset):
    """``n_pairs`` simulated pairs of simulator preset ``preset`` (e.g. ``'kitti-like'``) from ``seed``."""

    loads_in_worker = False

    def __init__(self, preset: str, n_pairs: int, seed: int = 0, name: Optional[str] = None):
        if n_pairs < 1:
            raise ValueError(f"{preset}: n_pairs must be at least 1, got {n_pairs}")
        self.preset = preset
        self.n_pairs = int(n_pairs)
        self.seed = int(seed)
        self.name = name or preset
        self._pairs: Optional[list[RegistrationPair]] = None
        self._lock = threading.Lock()

    @property
    def criteria(self) -> SuccessCriteria:  # type: ignore[override]
        return self._generated()[0].criteria

    def __len__(self) -> int:
        return self.n_pairs

    def pair_id(self, index: int) -> str:
        return f"{self.preset}/seed{self.seed}/{self._check_index(index)}"

    def load(self, index: int) -> RegistrationPair:
        return self._generated()[self._check_index(index)]

    def calibration_pairs(self, n: int) -> "SimDataset":
        return SimDataset(self.preset, n, self.seed + CALIBRATION_SEED_OFFSET, name=self.name)

    def test_indices(self, n: Optional[int], calibration: int = 0) -> list[int]:
        return list(range(len(self) if n is None else min(n, len(self))))

    def prepare(self) -> None:
        self._generated()

    @property
    def ready(self) -> bool:
        return self._pairs is not None

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_lock"] = None  # locks do not pickle; a copy in another process makes its own pairs
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    def _generated(self) -> list[RegistrationPair]:
        with self._lock:  # a benchmark prepares sets in a background thread while the main thread may ask too
            if self._pairs is None:
                from bufferx_o3d.sim import generate_pairs

                made = generate_pairs(self.preset, self.n_pairs, self.seed)
                if len(made) != self.n_pairs:
                    raise ValueError(f"{self.preset}: the simulator made {len(made)} pairs, {self.n_pairs} were asked")
                self._pairs = [self._convert(k, p) for k, p in enumerate(made)]
            return self._pairs

    def _convert(self, k: int, p: Any) -> RegistrationPair:
        criteria = as_criteria(dict(p.criteria))
        source = as_points(p.source, name=f"{self.preset} pair {k} source")
        target = as_points(p.target, name=f"{self.preset} pair {k} target")
        T_gt = as_transform(p.T_gt, f"{self.preset} pair {k} T_gt")
        info = overlap_information_matrix(source, target, T_gt) if criteria.rmse is not None else None
        meta = {"preset": self.preset, "seed": self.seed, "overlap": float(p.overlap), **dict(p.meta)}
        return RegistrationPair(self.name, self.pair_id(k), source, target, T_gt, criteria, info, meta)
