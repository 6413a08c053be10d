"""Training mixtures: which simulator presets a run draws its patch pairs from.

A mixture names presets; the cache holds one shard per ``(preset, seed)`` in one folder
(``<preset>_seed<NNNNN>.npz``), built seed by seed with every preset at each seed so that a cache cut
short still covers every sensor family. The default weights are trained on ``all-sensors``: every
simulated family (RGB-D fragments, iPhone depth, terrestrial laser scanning, spinning LiDARs of 16-128
beams, solid-state and FMCW LiDARs, a rotating 2-D scanner, heterogeneous pairs, object-scale
structured light), on handheld, tripod, cart, vehicle, wheeled-robot and legged platforms. The real
scans stay held out, so the weights are zero-shot on every real dataset.

A single preset name is a one-preset mixture, so ``--preset 3dmatch-like`` trains the paper-protocol
single-domain weights.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Callable, Iterable, Optional, Union

from ..config import BufferXConfig
from ..sim.presets import list_presets

MIXTURES: dict[str, tuple[str, ...]] = {
    "all-sensors": (
        "3dmatch-like",
        "3dlomatch-like",
        "scannetpp-iphone-like",
        "scannetpp-faro-like",
        "tiers-like",
        "tiers-hetero-like",
        "kitti-like",
        "wod-like",
        "kaist-like",
        "kaist-hetero-like",
        "mit-like",
        "oxford-like",
        "eth-like",
        "objects-like",
    ),
}


def training_config(network_width: int = 1) -> BufferXConfig:
    """The config the patch-pair shards and the networks of ``bufferx train`` are built with.

    The inference defaults, except the radius estimate's FPS candidates, pinned at the 16 per query that the shards
    of the bundled weights were built with (inference moved to 8 later, for speed): the shards, and so the weights,
    of a rebuild do not move when an inference default does."""
    return BufferXConfig(bootstrapping={"radius_fps_candidates": 16}, patch={"network_width": network_width})


def mixture_presets(name: str) -> tuple[str, ...]:
    """The presets of mixture ``name``, or ``(name,)`` for a simulator preset; ``ValueError`` otherwise."""
    if name in MIXTURES:
        return MIXTURES[name]
    if name in list_presets():
        return (name,)
    raise ValueError(
        f"unknown training mixture or preset {name!r}; mixtures: {', '.join(MIXTURES)}; "
        f"presets: {', '.join(list_presets())}"
    )


def shard_plan(presets: Iterable[str], seeds: Iterable[int]) -> list[tuple[str, int]]:
    """``(preset, seed)`` in build order: seed by seed, every preset at each seed."""
    presets = list(presets)
    return [(p, s) for s in seeds for p in presets]


def shard_path(folder: Union[str, os.PathLike], preset: str, seed: int) -> Path:
    return Path(folder) / f"{preset}_seed{seed:05d}.npz"


def build_mixture_cache(
    presets: Iterable[str],
    seeds: Iterable[int],
    folder: Union[str, os.PathLike],
    config: BufferXConfig,
    split: str = "train",
    on_shard: Optional[Callable[[Path, float], None]] = None,
    **kwargs,
) -> list[Path]:
    """Build the shards of :func:`shard_plan` into ``folder`` (existing shards are kept: a rerun resumes).

    ``on_shard(path, seconds)`` is called after each new shard; ``kwargs`` go to
    :func:`~bufferx_o3d.train.data.build_sim_cache`.
    """
    import time

    from .data import build_sim_cache

    written = []
    for preset, seed in shard_plan(presets, seeds):
        path = shard_path(folder, preset, seed)
        if path.exists():
            written.append(path)
            continue
        t0 = time.monotonic()
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            out = build_sim_cache(preset, [seed], folder, config, split=split, **kwargs)
        written += out
        if out and on_shard is not None:
            on_shard(out[0], time.monotonic() - t0)
    return written
