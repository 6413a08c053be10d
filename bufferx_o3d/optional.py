"""Optional dependencies, imported where they are used, with an error that names the extra to install."""

from __future__ import annotations

import importlib
from types import ModuleType

EXTRAS = {"kiss_icp": "pipelines", "gtsam": "pipelines", "kiss_matcher": "matcher", "ray": "ray", "rosbags": "ros"}
"""the extra of ``pyproject.toml`` that brings each optional top-level package"""

PACKAGES = {
    "kiss_icp": "kiss-icp",
    "gtsam": "gtsam",
    "kiss_matcher": "kiss-matcher",
    "ray": "ray",
    "rosbags": "rosbags",
}


class MissingDependency(ImportError):
    """An optional dependency is not installed (the message says which extra brings it)."""


def require(module: str, needed_by: str) -> ModuleType:
    """Import ``module`` (e.g. ``"kiss_icp.kiss_icp"``) or raise :class:`MissingDependency` (an ``ImportError``)
    saying what needs it and how to install it: ``pip install 'bufferx-o3d[EXTRA]'``."""
    top = module.partition(".")[0]
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        if exc.name is not None and exc.name.partition(".")[0] != top:
            raise  # the package is there but something it imports is broken: keep the real error
        extra = EXTRAS.get(top)
        hint = f"pip install 'bufferx-o3d[{extra}]'" if extra else f"pip install {PACKAGES.get(top, top)}"
        raise MissingDependency(f"{needed_by} needs {PACKAGES.get(top, top)}, an optional dependency: {hint}") from exc
