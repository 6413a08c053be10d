"""Presets named after the benchmark datasets they mirror (paper Table A2), plus an object-scale one.

Each preset fixes the scene generator, the sensor model(s), the platform and its trajectory, the
pair rule (overlap for indoor fragments and tripod stations, distance ``tau_dist`` for drives and
walks) and the success criteria of Table A2.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from typing import Callable

import numpy as np

from .scenes import build_campus, build_forest, build_interior, build_object, build_room, build_streets
from .scenes.base import Scene
from .sensors import get_sensor
from .trajectories import ground_robot_trajectory, orbit_views, tripod_stations, vehicle_trajectory

CRITERIA_3DMATCH = {"rte": 0.3, "rre": 15.0, "rmse": 0.2}
CRITERIA_OUTDOOR = {"rte": 2.0, "rre": 5.0}

Trajectory = Callable[..., list[np.ndarray]]


@dataclass(frozen=True)
class Preset:
    """Everything needed to simulate one dataset-like benchmark."""

    name: str
    mirrors: str
    environment: str
    platform: str
    acquisition: str  # "fragments" (fused handheld depth frames) or "scans" (one sweep per pose)
    sensors: tuple[str, ...]  # one is drawn per scene; heterogeneous presets pair two different ones
    scene: Callable[[np.random.Generator], Scene]
    criteria: dict[str, float]
    scale_m: float
    real_points_per_frame: int
    real_range_m: float
    trajectory: Trajectory | None = None  # (scene, n_poses, rng) -> poses, for "scans"
    spacing_m: float = 1.0  # distance between successive poses of the trajectory (tau rule)
    tau_dist: float = 0.0
    overlap: tuple[float, float] = (0.0, 1.01)
    overlap_voxel: float = 0.025
    heterogeneous: bool = False
    revisit: bool = False  # sequences lap a loop of the road network
    frames: int = 50
    stride: int = 80
    max_fragments: int = 8
    fusion_voxel: float = 0.008
    pairs_per_scene: int = 4
    simplified: str = ""

    def poses_per_scene(self) -> int:
        """How many trajectory poses one scene needs for ``pairs_per_scene`` pairs."""
        if self.tau_dist > 0:
            return int(np.ceil(self.pairs_per_scene * self.tau_dist / self.spacing_m * 1.15)) + 3
        return self.pairs_per_scene + 3

    def describe(self) -> dict:
        """JSON-ready summary for manifests and ``--list``."""
        out = {
            "preset": self.name,
            "mirrors": self.mirrors,
            "environment": self.environment,
            "platform": self.platform,
            "acquisition": self.acquisition,
            "sensors": [get_sensor(s).describe() for s in self.sensors],
            "heterogeneous": self.heterogeneous,
            "scale_m": self.scale_m,
            "criteria": dict(self.criteria),
            "real_points_per_frame": self.real_points_per_frame,
            "real_range_m": self.real_range_m,
            "simplified": self.simplified,
        }
        if self.acquisition == "fragments":
            out.update(frames_per_fragment=self.frames, fusion_voxel_m=self.fusion_voxel)
        if self.tau_dist > 0:
            out.update(pair_rule=f"distance >= {self.tau_dist} m")
        else:
            out.update(pair_rule=f"overlap in [{self.overlap[0]}, {min(self.overlap[1], 1.0)}]")
        return out


def _object_views(scene: Scene, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    size = float(scene.meta["size_m"])
    return orbit_views(scene, n, rng, distance=(max(0.2, 1.3 * size + 0.1), min(0.95, 2.0 * size + 0.2)))


def _oxford_platform(scene: Scene, n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Newer College: sequence 05 from a quadruped, 01 and 07 handheld."""
    if rng.random() < 1 / 3:
        return ground_robot_trajectory(scene, n, rng, 0.1, 0.6, jitter_deg=1.0, bob=0.02, bob_wavelength=0.5)
    return ground_robot_trajectory(scene, n, rng, 0.1, 1.4, jitter_deg=3.0, yaw_wobble_deg=15.0)


_INDOOR = (
    "furniture and rooms built from boxes, cylinders, cones and spheres; TSDF fusion with exact poses "
    "(no camera drift); no colour, motion blur or multipath"
)
_LIDAR = (
    "static scenes (no moving cars or people); no motion distortion within a sweep; no intensity; "
    "Gaussian range noise, grazing-angle and random dropouts"
)

# fmt: off
_PRESETS = [
    Preset("3dmatch-like", "3DMatch (Zeng et al. 2017)", "rooms, apartments", "handheld", "fragments",
           ("kinect",), build_room, CRITERIA_3DMATCH, 3.5, 336_274, 3.5, overlap=(0.3, 1.01), simplified=_INDOOR),
    Preset("3dlomatch-like", "3DLoMatch (Huang et al. 2021)", "rooms, apartments", "handheld", "fragments",
           ("kinect",), build_room, CRITERIA_3DMATCH, 3.5, 336_274, 3.5, overlap=(0.1, 0.3), max_fragments=10,
           simplified=_INDOOR),
    Preset("scannetpp-iphone-like", "ScanNet++ iPhone (Yeshwanth et al. 2023)", "rooms, building interiors",
           "handheld", "fragments", ("iphone_lidar",), build_room, {"rte": 0.3, "rre": 15.0}, 3.5, 444_876, 3.5,
           overlap=(0.4, 1.01), fusion_voxel=0.015,
           simplified=_INDOOR + "; iPhone depth as a pinhole with range-proportional noise"),
    Preset("scannetpp-faro-like", "ScanNet++ FARO (virtual TLS scans, paper App. B)", "rooms, apartments",
           "tripod", "scans", ("faro_focus",), build_room, {"rte": 0.3, "rre": 15.0}, 7.0, 1_381_013, 7.0,
           trajectory=partial(tripod_stations, spacing=(1.5, 4.0), height=(1.2, 1.7)), overlap=(0.3, 1.01),
           overlap_voxel=0.05, pairs_per_scene=3,
           simplified="ray cast against the mesh (the paper ray casts a merged point cloud); 0.2 deg grid"),
    Preset("tiers-like", "TIERS (Qingqing et al. 2022)", "building interiors", "cart", "scans",
           ("vlp16", "os1_64", "os0_128"), build_interior, CRITERIA_OUTDOOR, 60.0, 34_777, 110.0,
           trajectory=partial(ground_robot_trajectory, spacing=0.1, height=1.0, jitter_deg=0.5), spacing_m=0.1,
           tau_dist=5.0, overlap_voxel=0.1, simplified=_LIDAR + "; one floor, no glass; tau_dist 5 m (our choice)"),
    Preset("kitti-like", "KITTI odometry (Geiger et al. 2012)", "urban streets", "vehicle", "scans", ("hdl64e",),
           partial(build_streets, size=160.0), CRITERIA_OUTDOOR, 80.0, 123_518, 80.0,
           trajectory=partial(vehicle_trajectory, spacing=1.0, height=1.73), spacing_m=1.0, tau_dist=10.0,
           overlap_voxel=0.3, revisit=True, simplified=_LIDAR + "; the ego car body is not modelled"),
    Preset("wod-like", "Waymo Open Dataset (Sun et al. 2020)", "urban streets", "vehicle", "scans",
           ("laser_bear_honeycomb",), partial(build_streets, size=200.0), CRITERIA_OUTDOOR, 120.0, 143_960, 120.0,
           trajectory=partial(vehicle_trajectory, spacing=1.0, height=2.1), spacing_m=1.0, tau_dist=10.0,
           overlap_voxel=0.3, revisit=True,
           simplified=_LIDAR + "; one LiDAR (the top unit's field of view) in a honeycomb lattice"),
    Preset("kaist-like", "HeLiPR KAIST05 (Jung et al. 2023)", "campus", "vehicle", "scans",
           ("livox_avia", "aeva_aeries2", "os2_128"), partial(build_campus, size=240.0), CRITERIA_OUTDOOR, 240.0,
           68_790, 240.0, trajectory=partial(vehicle_trajectory, spacing=1.0, height=1.9), spacing_m=1.0,
           tau_dist=10.0, overlap_voxel=0.3, revisit=True, simplified=_LIDAR),
    Preset("mit-like", "Kimera-Multi 10_14 acl_jackal (Tian et al. 2023)", "campus", "wheeled robot", "scans",
           ("vlp16",), partial(build_campus, size=100.0), CRITERIA_OUTDOOR, 100.0, 24_792, 100.0,
           trajectory=partial(ground_robot_trajectory, spacing=0.15, height=0.45, jitter_deg=2.0), spacing_m=0.15,
           tau_dist=5.0, overlap_voxel=0.3, simplified=_LIDAR),
    Preset("oxford-like", "Newer College 01/05/07 (Ramezani et al. 2020)", "campus", "quadruped / handheld",
           "scans", ("os1_64",), partial(build_campus, size=100.0), CRITERIA_OUTDOOR, 100.0, 55_914, 100.0,
           trajectory=_oxford_platform, spacing_m=0.1, tau_dist=5.0, overlap_voxel=0.3, simplified=_LIDAR),
    Preset("eth-like", "ETH gazebo / wood (Pomerleau et al. 2012)", "forest, park", "tripod", "scans",
           ("hokuyo_utm30lx_rotating",), partial(build_forest, size=85.0), {"rte": 0.3, "rre": 2.0}, 85.0,
           96_884, 30.0, trajectory=partial(tripod_stations, spacing=(3.0, 7.0), height=(1.0, 1.6)),
           overlap=(0.3, 1.01), overlap_voxel=0.2, pairs_per_scene=3,
           simplified=_LIDAR + "; trees are cylinders and blobs (no leaves), terrain is a smooth height field"),
    Preset("objects-like", "(beyond the paper) table-top parts and objects", "objects 10-50 cm", "turntable / orbit",
           "scans", ("structured_light_scanner",), build_object, {"rte": 0.01, "rre": 5.0}, 0.5, 0, 1.0,
           trajectory=_object_views, overlap=(0.3, 1.01), overlap_voxel=0.005, pairs_per_scene=3,
           simplified="objects from primitives without texture; one depth shot per view, no turntable in view"),
]
# fmt: on


def _heterogeneous(base: str, name: str, mirrors: str, note: str) -> Preset:
    """``base`` with source and target scanned by two different of its sensors (no laps of the loop); ``note``
    says how the sensors are mounted."""
    preset = next(p for p in _PRESETS if p.name == base)
    return replace(
        preset, name=name, mirrors=mirrors, heterogeneous=True, revisit=False, simplified=f"{_LIDAR}; {note}"
    )


_PRESETS.insert(
    5,
    _heterogeneous(
        "tiers-like", "tiers-hetero-like", "TIERS heterogeneous pairs", "all sensors at the same mount point"
    ),
)
_PRESETS.insert(
    9, _heterogeneous("kaist-like", "kaist-hetero-like", "HeLiPR heterogeneous pairs", "sensors share one mount")
)
PRESETS: dict[str, Preset] = {p.name: p for p in _PRESETS}


def list_presets() -> list[str]:
    """Names of all presets."""
    return list(PRESETS)


def get_preset(name: str) -> Preset:
    """The preset called ``name``; ``ValueError`` lists the valid names otherwise."""
    if name not in PRESETS:
        raise ValueError(f"unknown simulator preset {name!r}; choose one of: {', '.join(PRESETS)}")
    return PRESETS[name]
