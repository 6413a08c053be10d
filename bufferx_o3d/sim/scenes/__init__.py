"""Procedural scenes as triangle meshes, seeded and reproducible."""

from .base import FreeSpace, Scene
from .rooms import build_room

__all__ = ["FreeSpace", "Scene", "build_room"]
