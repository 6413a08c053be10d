"""Pipelines around BUFFER-X: refinement, pose graphs, loop closure, multiway and multi-session mapping.

Installed as ``bufferx_o3d.pipelines``. KISS-ICP and GTSAM are an optional extra of the distribution
(``pip install 'bufferx-o3d[pipelines]'``) and are imported by the modules that use them, on first use, so
that e.g. :func:`registration_fpfh_ransac` works without either. Every pipeline takes the global registration
as a callable ``global_registration(source, target) -> o3d.pipelines.registration.RegistrationResult``, by
default :func:`bufferx_o3d.registration_bufferx`; :func:`registration_fpfh_ransac` is Open3D's classic one.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "baseline": ["registration_fpfh_ransac"],
    "global_registration": ["GlobalRegistration", "global_registration_for_example", "make_global_registration"],
    "loop_closure": [
        "LoopClosure",
        "LoopClosureConfig",
        "find_loop_closures",
        "propose_candidates",
        "verify_loop_closure",
    ],
    "mapping": ["merge_scans", "write_map"],
    "multi_session": [
        "MultiSessionConfig",
        "MultiSessionResult",
        "Session",
        "SessionAlignmentError",
        "SessionMap",
        "align_sessions",
        "map_sessions",
    ],
    "multiway": ["MultiwayConfig", "MultiwayResult", "multiway_registration"],
    "odometry": ["KissOdometry", "compute_odometry"],
    "place_recognition": [
        "BufferXPlaceConfig",
        "BufferXPlaceDescriptor",
        "ScanContext",
        "ScanContextConfig",
        "describe_scans",
        "make_place_describer",
        "retrieve",
    ],
    "pose_graph": ["EdgeNoise", "PoseGraph", "PoseGraphConfig"],
    "refine": ["Refinement", "PipelineRefinementConfig", "refine_registration"],
    "scale": ["RegistrationScale", "compute_registration_scale", "scale_from_bootstrap"],
    "slam": ["LoopClosingSLAM", "SLAMConfig"],
    "verification": ["InProcessEngine", "RayEngine", "RegistrationFactory", "VerificationJob", "make_engine"],
}
_REEXPORTS = {"bufferx_o3d.metrics": ["absolute_trajectory_error", "registration_error"]}
_WHERE = {name: f"{__name__}.{module}" for module, names in _EXPORTS.items() for name in names}
_WHERE.update({name: module for module, names in _REEXPORTS.items() for name in names})

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    """Import the module that defines ``name`` on first use (PEP 562)."""
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
