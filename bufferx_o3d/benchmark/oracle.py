"""The paper's "oracle" setting for baselines: the best voxel size per dataset, found by a sweep.

Each baseline runs at every voxel of a grid on a few calibration pairs of the dataset (never its test pairs);
the voxel with the most successes wins, ties going to the lower median RTE of the successes, then the faster
(so when no voxel succeeds, the fastest is kept; the report shows the sweep's score next to each choice).
The grid spans the sizes in common use, from 3DMatch's 2.5 cm to outdoor LiDAR's 0.3-0.5 m.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np

DEFAULT_VOXEL_GRID = (0.025, 0.05, 0.1, 0.2, 0.4)


def parse_voxel_grid(text: str) -> tuple[float, ...]:
    """``'0.025,0.05,0.1'`` -> ``(0.025, 0.05, 0.1)``; values must be positive and distinct."""
    try:
        grid = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"voxel grid: expected comma-separated sizes in metres, got {text!r}") from None
    if not grid or any(not (v > 0 and np.isfinite(v)) for v in grid):
        raise ValueError(f"voxel grid: sizes must be positive metres, got {text!r}")
    if len(set(grid)) != len(grid):
        raise ValueError(f"voxel grid: sizes repeat in {text!r}")
    return grid


def choose_voxel(records: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The winning voxel among calibration records (each with ``voxel_size``, ``success``, ``rte``, ``total_time``).

    Returns ``{'voxel_size', 'successes', 'pairs', 'sweep': {voxel: successes}}``.
    """
    by_voxel: dict[float, list[Mapping[str, Any]]] = {}
    for r in records:
        by_voxel.setdefault(float(r["voxel_size"]), []).append(r)
    if not by_voxel:
        raise ValueError("no calibration records to choose a voxel size from")

    def key(v: float) -> tuple[float, float, float]:
        rs = by_voxel[v]
        ok = [r["rte"] for r in rs if r["success"]]
        median_rte = float(np.median(ok)) if ok else float("inf")
        return (-len(ok), median_rte, sum(float(r["total_time"]) for r in rs))

    best = min(sorted(by_voxel), key=key)
    return {
        "voxel_size": best,
        "successes": sum(bool(r["success"]) for r in by_voxel[best]),
        "pairs": len(by_voxel[best]),
        "sweep": {f"{v:g}": sum(bool(r["success"]) for r in by_voxel[v]) for v in sorted(by_voxel)},
    }
