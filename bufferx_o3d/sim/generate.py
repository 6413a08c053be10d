"""Entry points: pairs and sequences for a preset, seeded and reproducible."""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .acquisition import fragment_pairs
from .pairs import ScanPair
from .presets import get_preset


def scene_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of scene ``index`` of a dataset seeded with ``seed`` (independent streams)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index)]))


def generate_pairs(preset_name: str, n_pairs: int, seed: int = 0,
                   progress: Optional[Callable[[int], None]] = None) -> list[ScanPair]:
    """``n_pairs`` pairs of the preset, drawn from as many scenes as needed (same seed, same output).

    ``progress`` is called with the number of pairs made so far after each scene.
    """
    if n_pairs < 1:
        raise ValueError(f"n_pairs must be >= 1, got {n_pairs}")
    preset = get_preset(preset_name)
    pairs: list[ScanPair] = []
    max_scenes = 10 * n_pairs + 20
    for index in range(max_scenes):
        rng = scene_rng(seed, index)
        scene = preset.scene(rng)
        meta = {"preset": preset.name, "seed": int(seed), "scene_index": index, "scene": scene.meta,
                "sensor": preset.sensor().describe()}
        want = min(preset.pairs_per_scene, n_pairs - len(pairs))
        if preset.acquisition == "fragments":
            new = fragment_pairs(scene, preset.sensor(), rng, frames=preset.frames, stride=preset.stride,
                                 max_fragments=preset.max_fragments, overlap=preset.overlap, max_pairs=want,
                                 voxel_size=preset.fusion_voxel, criteria=preset.criteria, meta=meta)
        else:
            raise ValueError(f"preset {preset.name!r}: acquisition {preset.acquisition!r} is not supported")
        pairs += new
        if progress is not None:
            progress(len(pairs))
        if len(pairs) >= n_pairs:
            return pairs
    raise ValueError(f"preset {preset.name!r}: only {len(pairs)} of {n_pairs} pairs found in {max_scenes} scenes")
