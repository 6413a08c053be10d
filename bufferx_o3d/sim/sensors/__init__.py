"""Sensor models: beam patterns, range limits and noise of real depth cameras, LiDARs and scanners."""

from __future__ import annotations

from typing import Callable

from .base import RangeSensor, check_pose
from .depth_camera import DepthCamera, iphone_lidar, kinect, structured_light_scanner
from .scanners import RotatingScanner2D, TerrestrialScanner, faro_focus, hokuyo_rotating
from .solid_state import RasterLidar, RisleyLidar, aeva_aeries2, livox_avia
from .spinning import SpinningLidar, hdl64e, laser_bear_honeycomb, os0_128, os1_64, os2_128, vlp16

SENSORS: dict[str, Callable[[], RangeSensor]] = {
    "kinect": kinect,
    "iphone_lidar": iphone_lidar,
    "structured_light_scanner": structured_light_scanner,
    "faro_focus": faro_focus,
    "vlp16": vlp16,
    "hdl64e": hdl64e,
    "os1_64": os1_64,
    "os0_128": os0_128,
    "os2_128": os2_128,
    "livox_avia": livox_avia,
    "aeva_aeries2": aeva_aeries2,
    "laser_bear_honeycomb": laser_bear_honeycomb,
    "hokuyo_utm30lx_rotating": hokuyo_rotating,
}


def get_sensor(name: str) -> RangeSensor:
    """The sensor model called ``name`` (see ``SENSORS``)."""
    if name not in SENSORS:
        raise ValueError(f"unknown sensor {name!r}; choose one of: {', '.join(SENSORS)}")
    return SENSORS[name]()


__all__ = [
    "RangeSensor",
    "DepthCamera",
    "SpinningLidar",
    "RisleyLidar",
    "RasterLidar",
    "TerrestrialScanner",
    "RotatingScanner2D",
    "SENSORS",
    "get_sensor",
    "check_pose",
    "kinect",
    "iphone_lidar",
    "structured_light_scanner",
    "faro_focus",
    "hokuyo_rotating",
    "vlp16",
    "hdl64e",
    "os1_64",
    "os0_128",
    "os2_128",
    "livox_avia",
    "aeva_aeries2",
    "laser_bear_honeycomb",
]
