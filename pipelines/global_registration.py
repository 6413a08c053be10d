"""The injectable global registration: ``(source, target) -> o3d.pipelines.registration.RegistrationResult``."""

from __future__ import annotations

from typing import Any, Callable, Literal, Optional

import numpy as np
import open3d as o3d

GlobalRegistration = Callable[[np.ndarray, np.ndarray], o3d.pipelines.registration.RegistrationResult]


SCAN_MAX_POINTS = 40_000
"""The pipelines' BUFFER-X registrations subsample larger scans to this many points at random first
(``BufferXConfig.max_points``; the library's default is 2 million). Bootstrapping's voxel size (from the principal
axes) and radii (quantiles of the distances between points) do not depend on the density, so a random subset
keeps them; it halves the cost of voxelizing, checking and sampling a dense LiDAR scan. Chosen on the consecutive
scan pairs the odometry re-registered on the OS0-128 walk of tuning seed 0 (125k points a scan; 11 of 11 right from
25,000 points up, the median error 0.27 -> 0.34 cm, 0.61 -> 0.42 s a pair) and the real KITTI scans of
``../shared/data`` (124k points; all 15 pairs registered at 2 million, 60,000 and 40,000 points, fast 1.06 -> 0.79 s
a pair, accurate 1.48 -> 1.11 s); docs/slam-cli.md. The loop closures and map sessions use it; the odometry's
re-registration keeps every point (``OdometryConfig.rescue_max_points``)."""


def make_global_registration(
    method: Literal["bufferx", "fpfh"] = "bufferx",
    preset: str = "accurate",
    weights: Optional[str] = None,
    device: Optional[str] = None,
    repetition_check: bool = True,
    measure_fit: bool = True,
    max_points: int = SCAN_MAX_POINTS,
) -> GlobalRegistration:
    """BUFFER-X (a :class:`bufferx_o3d.BufferXConfig` preset, bundled or given weights) or FPFH + RANSAC.

    For BUFFER-X the weights are loaded here, so a missing checkpoint fails at once with
    :class:`bufferx_o3d.weights.WeightsError` rather than at the first registration. ``repetition_check=False``
    turns off the success flag's repetition check (``ambiguity.min_repetition_margin`` 0), for a caller that
    judges the pose by other means (the odometry's rescue keeps it only where it fits the map better). The
    runner-up is never scored by its fit here, and scans are subsampled to ``max_points`` (:data:`SCAN_MAX_POINTS`;
    :func:`bufferx_config`). ``measure_fit=False``: BUFFER-X's result is not measured again on the inputs (its own
    fitness, no correspondence set: :func:`bufferx_o3d.api.to_registration_result`), for callers that refine and
    score the pose themselves (the odometry rescue, the loop closures).
    """
    if method == "fpfh":
        from .baseline import registration_fpfh_ransac

        return registration_fpfh_ransac
    if method != "bufferx":
        raise ValueError(f"unknown global registration {method!r}; choose 'bufferx' or 'fpfh'")
    from bufferx_o3d import BufferX
    from bufferx_o3d.api import to_registration_result

    registrar = BufferX(bufferx_config(preset, repetition_check, max_points), device=device, weights=weights)

    def registration_bufferx(source: np.ndarray, target: np.ndarray) -> o3d.pipelines.registration.RegistrationResult:
        return to_registration_result(registrar.register(source, target), source, target, measure=measure_fit)

    registration_bufferx.registrar = registrar  # type: ignore[attr-defined]  # its settings, for callers and tests
    return registration_bufferx


def bufferx_config(preset: str, repetition_check: bool = True, max_points: int = SCAN_MAX_POINTS) -> Any:
    """The :class:`bufferx_o3d.BufferXConfig` preset for the pipelines, with the success flag's repetition check off
    where ``repetition_check`` is False. The runner-up is not scored by its fit (``ambiguity.fit_rivals`` off, the
    support margin that ``success`` needs is kept): no pipeline reads that fit, they judge a pose by the map fit,
    free space and mutual consistency, and it is a refinement and three fits per registration. Scans of more
    than ``max_points`` points (:data:`SCAN_MAX_POINTS`) are subsampled to that many first."""
    from bufferx_o3d import BufferXConfig

    config = BufferXConfig.preset(preset)
    update = {"fit_rivals": False} | ({} if repetition_check else {"min_repetition_margin": 0.0})
    ambiguity = config.ambiguity.model_copy(update=update)
    return config.model_copy(update={"ambiguity": ambiguity, "max_points": min(config.max_points, max_points)})


def registration_settings(
    method: str = "bufferx",
    preset: str = "accurate",
    weights: Optional[str] = None,
    device: Optional[str] = None,
    repetition_check: bool = True,
    measure_fit: bool = True,
    max_points: int = SCAN_MAX_POINTS,
) -> dict[str, Any]:
    """What the results of :func:`make_global_registration` with these arguments depend on, resolved (a cache of
    them is keyed on it): the package version, and for BUFFER-X the preset's full settings, the device and the
    precision the networks run in there (:func:`bufferx_o3d.hardware.choose_precision`, as :class:`BufferX`
    resolves it), the SHA-256 of the weights file, and whether the fit is measured on the inputs."""
    from bufferx_o3d import __version__

    if method == "fpfh":
        return {"method": "fpfh", "version": __version__}
    if method != "bufferx":
        raise ValueError(f"unknown global registration {method!r}; choose 'bufferx' or 'fpfh'")
    from bufferx_o3d.hardware import choose_precision
    from bufferx_o3d.pipeline import resolve_device
    from bufferx_o3d.weights import weights_digest

    config = bufferx_config(preset, repetition_check, max_points)
    where = resolve_device(device)
    return {
        "method": "bufferx",
        "preset": preset,
        "config": config.model_dump(mode="json"),
        "device": where.type,
        "precision": choose_precision(config.precision, where),
        "weights": weights_digest(weights),
        "version": __version__,
        "measure_fit": measure_fit,
    }


def global_registration_for_example(method: str, quick: bool, weights: Optional[str]) -> GlobalRegistration:
    """The examples' choice: BUFFER-X's 'fast' preset in quick mode, 'accurate' otherwise, or FPFH.

    A missing or damaged checkpoint raises :class:`bufferx_o3d.weights.WeightsError` with the reason and what to
    pass instead (the examples print it and exit).
    """
    from bufferx_o3d.weights import WeightsError

    try:
        return make_global_registration(method, "fast" if quick else "accurate", weights)
    except WeightsError as exc:
        raise WeightsError(f"{exc}\nRun with --method fpfh, or pass --weights CHECKPOINT.") from None


def default_global_registration() -> GlobalRegistration:
    """``bufferx_o3d.registration_bufferx`` with its default (zero-shot) configuration."""
    from bufferx_o3d import registration_bufferx

    return registration_bufferx
