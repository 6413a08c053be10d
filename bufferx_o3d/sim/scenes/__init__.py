"""Procedural scenes as triangle meshes, seeded and reproducible."""

from .base import FreeSpace, PlacementError, RoadGraph, Scene
from .campus import build_campus
from .forest import build_forest
from .interiors import build_interior
from .objects import build_object
from .rooms import build_room
from .streets import build_streets

SCENE_BUILDERS = {
    "room": build_room,
    "interior": build_interior,
    "streets": build_streets,
    "campus": build_campus,
    "forest": build_forest,
    "object": build_object,
}

__all__ = [
    "FreeSpace",
    "PlacementError",
    "RoadGraph",
    "Scene",
    "SCENE_BUILDERS",
    "build_room",
    "build_interior",
    "build_streets",
    "build_campus",
    "build_forest",
    "build_object",
]
