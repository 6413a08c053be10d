"""Presets named after the benchmark datasets they mirror (paper Table A2), plus an object-scale one."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .scenes.base import Scene
from .scenes.rooms import build_room
from .sensors import RangeSensor, iphone_lidar, kinect

CRITERIA_3DMATCH = {"rte": 0.3, "rre": 15.0, "rmse": 0.2}


@dataclass(frozen=True)
class Preset:
    """Everything needed to simulate one dataset-like benchmark."""

    name: str
    mirrors: str
    environment: str
    acquisition: str  # "fragments" (fused handheld frames) or "scans" (one sweep per frame)
    sensor: Callable[[], RangeSensor]
    scene: Callable[[np.random.Generator], Scene]
    criteria: dict[str, float]
    scale_m: float
    real_points_per_frame: int
    real_range_m: float
    overlap: tuple[float, float] = (0.0, 1.01)
    tau_dist: float = 0.0
    frames: int = 50
    stride: int = 80
    max_fragments: int = 8
    fusion_voxel: float = 0.008
    pairs_per_scene: int = 4
    simplified: str = ""
    extra: dict = field(default_factory=dict)

    def describe(self) -> dict:
        """JSON-ready summary for manifests and ``--list``."""
        out = {"preset": self.name, "mirrors": self.mirrors, "environment": self.environment,
               "acquisition": self.acquisition, "sensor": self.sensor().describe(), "scale_m": self.scale_m,
               "criteria": dict(self.criteria), "real_points_per_frame": self.real_points_per_frame,
               "real_range_m": self.real_range_m, "simplified": self.simplified}
        if self.acquisition == "fragments":
            out.update(overlap=list(self.overlap), frames_per_fragment=self.frames, fusion_voxel_m=self.fusion_voxel)
        else:
            out.update(tau_dist_m=self.tau_dist)
        return out


_INDOOR_NOTE = ("furniture and rooms built from boxes, cylinders, cones and spheres; TSDF fusion of ideal poses "
                "(no camera drift); no colour, motion blur or multipath")

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in [
        Preset("3dmatch-like", "3DMatch (Zeng et al. 2017)", "room, apartment", "fragments", kinect, build_room,
               CRITERIA_3DMATCH, 3.5, 336_274, 3.5, overlap=(0.3, 1.01), simplified=_INDOOR_NOTE),
        Preset("3dlomatch-like", "3DLoMatch (Huang et al. 2021)", "room, apartment", "fragments", kinect,
               build_room, CRITERIA_3DMATCH, 3.5, 336_274, 3.5, overlap=(0.1, 0.3), max_fragments=10,
               simplified=_INDOOR_NOTE),
        Preset("scannetpp-iphone-like", "ScanNet++ iPhone", "room, interior", "fragments", iphone_lidar,
               build_room, {"rte": 0.3, "rre": 15.0}, 3.5, 444_876, 3.5, overlap=(0.4, 1.01),
               simplified=_INDOOR_NOTE + "; iPhone depth as a plain pinhole with range-proportional noise"),
    ]
}


def list_presets() -> list[str]:
    """Names of all presets."""
    return list(PRESETS)


def get_preset(name: str) -> Preset:
    """The preset called ``name``; ``ValueError`` lists the valid names otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown simulator preset {name!r}; choose one of: {', '.join(PRESETS)}")
    return PRESETS[name]
