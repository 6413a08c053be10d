"""Sensor models: beam patterns, range limits and noise of real depth cameras, LiDARs and scanners."""

from .base import RangeSensor, check_pose
from .depth_camera import DepthCamera, iphone_lidar, kinect

__all__ = ["RangeSensor", "DepthCamera", "check_pose", "kinect", "iphone_lidar"]
