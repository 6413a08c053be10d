"""Sensor simulator: procedural scenes, real sensor models, scan pairs and sequences with exact ground truth."""

from .generate import generate_pairs, generate_sequence
from .pairs import ScanPair, ScanSequence
from .presets import Preset, get_preset, list_presets

__all__ = ["generate_pairs", "generate_sequence", "ScanPair", "ScanSequence", "Preset", "get_preset", "list_presets"]
