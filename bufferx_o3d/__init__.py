"""bufferx-o3d: zero-shot point cloud registration (BUFFER-X) for Open3D pipelines."""

from importlib.metadata import PackageNotFoundError, version

from .api import (
    compute_bufferx_feature,
    matching_distance,
    registration_bufferx,
    registration_bufferx_based_on_feature_matching,
)
from .config import BufferXConfig
from .pipeline import BufferX, BufferXResult

try:
    __version__ = version("bufferx-o3d")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0"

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
