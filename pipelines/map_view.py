"""A top view of a map a person can check (PNG, matplotlib, headless): the map's points, trajectories drawn over
them and loop closures as lines between the two places they join."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from bufferx_o3d.sampling import random_subset
from bufferx_o3d.visualize import save_figure

SESSION_COLOURS = ("#1f77b4", "#d62728", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
CLOSURE_COLOUR = "#2ca02c"
"""closures are green; no trajectory is"""


@dataclass(frozen=True)
class Line:
    """How a trajectory is drawn: ``positions`` ``(N, 3)`` in the map frame (the poses of a
    :class:`.sequence.Track`, the ground truth, ...), its label, colour, line style and width."""

    label: str
    positions: np.ndarray
    colour: str
    style: str = "-"
    width: float = 1.6


def render_top_view(
    path: Path,
    map_points: np.ndarray,
    lines: Sequence[Line],
    closures: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    closure_label: str = "loop closures",
    title: Optional[str] = None,
    max_points: int = 200_000,
) -> Path:
    """Write a top view (x-y) of ``map_points`` (grey, darker higher up), the ``lines`` and the ``closures``
    (green lines between the two positions each joins) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = random_subset(np.asarray(map_points, dtype=np.float64), max_points, np.random.default_rng(0))
    paths = [np.asarray(t.positions, dtype=np.float64).reshape(-1, 3) for t in lines]
    xy = np.concatenate([p[:, :2] for p in paths] + [pts[:, :2]])
    lo, hi = np.percentile(xy, [0.5, 99.5], axis=0) if len(pts) else (xy.min(axis=0), xy.max(axis=0))
    if paths:  # every trajectory in view, however few map points lie around it
        lo = np.minimum(lo, np.concatenate(paths)[:, :2].min(axis=0))
        hi = np.maximum(hi, np.concatenate(paths)[:, :2].max(axis=0))
    pad = 0.05 * float((hi - lo).max()) + 1.0
    lo, hi = lo - pad, hi + pad
    aspect = float(np.clip((hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-6), 0.4, 2.5))
    fig, ax = plt.subplots(figsize=(9, 9 * aspect) if aspect <= 1 else (9 / aspect, 9), dpi=110)
    if len(pts):
        zlo, zhi = np.percentile(pts[:, 2], [2, 98])
        shade = np.clip((pts[:, 2] - zlo) / max(zhi - zlo, 1e-6), 0, 1)
        ax.scatter(pts[:, 0], pts[:, 1], s=0.2, c=shade, cmap="Greys", vmin=-0.3, vmax=1.3, linewidths=0, zorder=1)
    for t, p in zip(lines, paths):
        ax.plot(p[:, 0], p[:, 1], t.style, color=t.colour, lw=t.width, label=t.label, zorder=4)
        ax.plot(p[:1, 0], p[:1, 1], "o", color=t.colour, ms=4, zorder=5)
    for k, (a, b) in enumerate(closures):  # above the trajectories: a closure joins two places on them
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color=CLOSURE_COLOUR, lw=1.2, marker="o", ms=3, mfc="none", zorder=6,
                label=closure_label if k == 0 else None)  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    # below the axes, never over the map: matplotlib's "best" place scans every map point for each spot it tries
    # (2.5 s and 33 MB for a map of 200,000 points)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.07), ncol=2, fontsize=8, frameon=False)
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, path)
