"""bufferx-o3d: zero-shot point cloud registration (BUFFER-X) for Open3D pipelines.

The public API below is imported on first use (PEP 562), so that ``import bufferx_o3d.cli`` and
``bufferx COMMAND --help`` do not pay for torch and Open3D.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("bufferx-o3d")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

_WHERE = {
    "compute_bufferx_feature": "api",
    "matching_distance": "api",
    "registration_bufferx": "api",
    "registration_bufferx_based_on_feature_matching": "api",
    "BufferXConfig": "config",
    "BufferX": "pipeline",
    "BufferXResult": "pipeline",
}

__all__ = [
    "BufferX",
    "BufferXConfig",
    "BufferXResult",
    "compute_bufferx_feature",
    "matching_distance",
    "registration_bufferx",
    "registration_bufferx_based_on_feature_matching",
    "__version__",
]

if TYPE_CHECKING:  # for type checkers and IDEs: the same names, imported eagerly
    from .api import (
        compute_bufferx_feature,
        matching_distance,
        registration_bufferx,
        registration_bufferx_based_on_feature_matching,
    )
    from .config import BufferXConfig
    from .pipeline import BufferX, BufferXResult


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
