"""A top view of a map a person can check (PNG, matplotlib, headless): the map's points, trajectories drawn over
them and loop closures as lines between the two places they join."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from bufferx_o3d.sampling import random_subset

SESSION_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf")


@dataclass(frozen=True)
class Track:
    """A trajectory to draw: ``positions`` ``(N, 3)`` in the map frame."""

    label: str
    positions: np.ndarray
    colour: str
    style: str = "-"
    width: float = 1.6


def render_top_view(
    path: Path,
    map_points: np.ndarray,
    tracks: Sequence[Track],
    closures: Sequence[tuple[np.ndarray, np.ndarray]] = (),
    closure_label: str = "loop closures",
    title: Optional[str] = None,
    max_points: int = 200_000,
) -> Path:
    """Write a top view (x-y) of ``map_points`` (grey, darker higher up), the ``tracks`` and the ``closures``
    (green lines between the two positions each joins) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = random_subset(np.asarray(map_points, dtype=np.float64), max_points, np.random.default_rng(0))
    fig, ax = plt.subplots(figsize=(9, 9), dpi=110)
    if len(pts):
        lo, hi = np.percentile(pts[:, 2], [2, 98])
        shade = np.clip((pts[:, 2] - lo) / max(hi - lo, 1e-6), 0, 1)
        ax.scatter(pts[:, 0], pts[:, 1], s=0.2, c=shade, cmap="Greys", vmin=-0.3, vmax=1.3, linewidths=0, zorder=1)
    for k, (a, b) in enumerate(closures):
        ax.plot([a[0], b[0]], [a[1], b[1]], "-", color="#2ca02c", lw=1.0, alpha=0.8, zorder=3,
                label=closure_label if k == 0 else None)  # fmt: skip
    for t in tracks:
        xy = np.asarray(t.positions, dtype=np.float64).reshape(-1, 3)
        ax.plot(xy[:, 0], xy[:, 1], t.style, color=t.colour, lw=t.width, label=t.label, zorder=4)
        ax.plot(xy[:1, 0], xy[:1, 1], "o", color=t.colour, ms=4, zorder=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    everything = [np.asarray(t.positions)[:, :2] for t in tracks] + ([pts[:, :2]] if len(pts) else [])
    if everything:
        lo, hi = np.percentile(np.concatenate(everything), [0.5, 99.5], axis=0)
        lo = np.minimum(lo, np.min([np.asarray(t.positions)[:, :2].min(axis=0) for t in tracks], axis=0))
        hi = np.maximum(hi, np.max([np.asarray(t.positions)[:, :2].max(axis=0) for t in tracks], axis=0))
        pad = 0.05 * float((hi - lo).max()) + 1.0
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
