"""Pipelines around BUFFER-X: refinement, pose graphs, loop closure, multiway and multi-session mapping.

Optional extra of the distribution (``pip install bufferx-o3d[pipelines]``: KISS-ICP and GTSAM).
Every pipeline takes the global registration as a callable
``global_registration(source, target) -> o3d.pipelines.registration.RegistrationResult``, by default
:func:`bufferx_o3d.registration_bufferx`; :func:`registration_fpfh_ransac` is Open3D's classic one.
"""

from .baseline import registration_fpfh_ransac
from .global_registration import GlobalRegistration, global_registration_for_example, make_global_registration
from .loop_closure import LoopClosure, LoopClosureConfig, find_loop_closures, propose_candidates, verify_loop_closure
from .mapping import merge_scans, write_map
from .metrics import absolute_trajectory_error, registration_error
from .multi_session import MultiSessionConfig, MultiSessionResult, Session, SessionAlignmentError, align_sessions
from .multiway import MultiwayConfig, MultiwayResult, multiway_registration
from .odometry import KissOdometry, compute_odometry
from .pose_graph import EdgeNoise, PoseGraph, PoseGraphConfig
from .refine import Refinement, RefinementConfig, refine_registration
from .scale import RegistrationScale, compute_registration_scale, scale_from_bootstrap
from .slam import LoopClosingSLAM, SLAMConfig

__all__ = [
    "EdgeNoise",
    "GlobalRegistration",
    "KissOdometry",
    "LoopClosingSLAM",
    "LoopClosure",
    "LoopClosureConfig",
    "MultiSessionConfig",
    "MultiSessionResult",
    "MultiwayConfig",
    "MultiwayResult",
    "PoseGraph",
    "PoseGraphConfig",
    "Refinement",
    "RefinementConfig",
    "RegistrationScale",
    "SLAMConfig",
    "Session",
    "SessionAlignmentError",
    "absolute_trajectory_error",
    "align_sessions",
    "compute_odometry",
    "compute_registration_scale",
    "find_loop_closures",
    "global_registration_for_example",
    "make_global_registration",
    "merge_scans",
    "multiway_registration",
    "propose_candidates",
    "refine_registration",
    "registration_error",
    "registration_fpfh_ransac",
    "scale_from_bootstrap",
    "verify_loop_closure",
    "write_map",
]
