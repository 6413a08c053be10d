"""Benchmark datasets: standard file layouts and simulated mirrors, all yielding :class:`RegistrationPair`."""

from bufferx_o3d.datasets.base import PairDataset, RegistrationPair
from bufferx_o3d.datasets.registry import get_dataset, get_suite, list_datasets

__all__ = ["PairDataset", "RegistrationPair", "get_dataset", "get_suite", "list_datasets"]
