"""PNG renders of a scan or a pair: a top view and a perspective view (matplotlib, headless Agg)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from ..sampling import random_subset
from ..transforms import transform_points


def render_clouds(
    path: str | Path,
    clouds: Sequence[np.ndarray],
    title: str = "",
    colors: Optional[Sequence[str]] = None,
    max_points: int = 60_000,
    elevation: float = 35.0,
    azimuth: float = -60.0,
    dpi: int = 90,
    crop_radius: Optional[float] = None,
) -> Path:
    """Write a PNG with a top view (left) and a perspective view (right) of ``clouds`` (same frame).

    One cloud is coloured by height; several get one colour each (``colors``, default blue/orange/...).
    ``crop_radius`` keeps points within that horizontal distance of the origin (the sensor of a scan).
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    if len(clouds) == 0:
        raise ValueError("nothing to render: no clouds given")
    rng = np.random.default_rng(0)
    clouds = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in clouds]
    if crop_radius is not None:
        clouds = [c[np.linalg.norm(c[:, :2], axis=1) <= crop_radius] for c in clouds]
    clouds = [random_subset(c, max_points // len(clouds), rng) for c in clouds]
    if any(len(c) == 0 for c in clouds):
        raise ValueError("cannot render an empty cloud")
    palette = colors or ["tab:blue", "tab:orange", "tab:green", "tab:red"]
    allpts = np.concatenate(clouds)
    lo, hi = np.percentile(allpts, 1, axis=0), np.percentile(allpts, 99, axis=0)
    fig = plt.figure(figsize=(12, 5.5))
    ax0 = fig.add_subplot(1, 2, 1)
    ax1 = fig.add_subplot(1, 2, 2, projection="3d")
    size = float(np.clip(15000.0 / len(allpts), 0.1, 3.0))
    for k, c in enumerate(clouds):
        if len(clouds) == 1:
            col = np.clip((c[:, 2] - lo[2]) / max(hi[2] - lo[2], 1e-6), 0, 1)
            kw = {"c": col, "cmap": "turbo", "vmin": -0.1, "vmax": 1.1}
        else:
            kw = {"color": palette[k % len(palette)]}
        order = np.argsort(c[:, 2])
        ax0.scatter(
            c[order, 0], c[order, 1], s=size, linewidths=0, **({**kw, "c": kw["c"][order]} if "c" in kw else kw)
        )
        ax1.scatter(c[:, 0], c[:, 1], c[:, 2], s=size, linewidths=0, depthshade=False, **kw)
    ax0.set_aspect("equal")
    ax0.set_title("top view (x, y)")
    ax0.set_xlabel("x [m]")
    ax0.set_ylabel("y [m]")
    span = float((hi - lo).max()) / 2
    mid = (hi + lo) / 2
    ax1.set_xlim(mid[0] - span, mid[0] + span)
    ax1.set_ylim(mid[1] - span, mid[1] + span)
    ax1.set_zlim(mid[2] - span, mid[2] + span)
    ax1.view_init(elev=elevation, azim=azimuth)
    ax1.set_title("perspective")
    ax1.set_axis_off()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def render_pair(
    path: str | Path, source: np.ndarray, target: np.ndarray, T: np.ndarray, title: str = "", **kwargs
) -> Path:
    """Render ``source`` mapped by ``T`` (blue) over ``target`` (orange), in the target frame."""
    T = np.asarray(T, dtype=np.float64)
    moved = transform_points(T, source)
    return render_clouds(path, [moved, np.asarray(target, dtype=np.float64)], title=title, **kwargs)
