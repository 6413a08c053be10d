"""Pictures a person can check: a registration before and after, as a PNG (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from .sampling import random_subset
from .transforms import transform_points


def render_registration(
    source: np.ndarray,
    target: np.ndarray,
    transformation: np.ndarray,
    path: Path,
    title: Optional[str] = None,
    max_points: int = 30000,
) -> Path:
    """Top views (x-y) of the pair before (identity) and after applying ``transformation``.

    Source in orange, target in blue; both panels share the target's extent.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    src = random_subset(np.asarray(source), max_points, np.random.default_rng(1))
    tgt = random_subset(np.asarray(target), max_points, np.random.default_rng(2))
    moved = transform_points(transformation, src)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6), dpi=100)
    for ax, s, name in ((axes[0], src, "before (identity)"), (axes[1], moved, "after BUFFER-X")):
        ax.scatter(tgt[:, 0], tgt[:, 1], s=0.3, c="#1f77b4", alpha=0.5, linewidths=0, label="target")
        ax.scatter(s[:, 0], s[:, 1], s=0.3, c="#ff7f0e", alpha=0.5, linewidths=0, label="source")
        ax.set_title(name)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        lo, hi = np.percentile(np.vstack([tgt, moved])[:, :2], [0.5, 99.5], axis=0)
        pad = 0.05 * float((hi - lo).max())
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
    axes[0].legend(loc="upper right", markerscale=20)
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def save_figure(fig, path) -> Path:
    """Lay out ``fig``, write it to ``path`` (folders made as needed), close it and return the path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
