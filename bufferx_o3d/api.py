"""The Open3D-facing API: Open3D types in, Open3D types out.

* :func:`registration_bufferx` — the zero-shot one-call form (no voxel size, no radius).
* :func:`compute_bufferx_feature` — a drop-in for ``compute_fpfh_feature``: keypoints plus an
  ``o3d.pipelines.registration.Feature`` that Open3D's own
  ``registration_ransac_based_on_feature_matching`` accepts unchanged, with :func:`matching_distance` as its
  ``max_correspondence_distance``.
* :func:`registration_bufferx_based_on_feature_matching` — the same parameters, in the same order,
  as Open3D's ``registration_ransac_based_on_feature_matching``, with BUFFER-X's hierarchical
  inlier search in front of the RANSAC.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Optional, Sequence, Union

import numpy as np
import open3d as o3d
import torch

from .bootstrapping import estimate
from .config import BufferXConfig
from .diagnosis import diagnose
from .io import as_points, to_open3d
from .pipeline import BufferX, BufferXResult, prepare_cloud
from .sampling import keypoint_spacing, voxel_down
from .validation import RefusalError

reg = o3d.pipelines.registration


@lru_cache(maxsize=4)
def _cached_registrar(config_json: str, device: str, weights: Optional[str]) -> BufferX:
    return BufferX(BufferXConfig.model_validate_json(config_json), device=device, weights=weights)


def _registrar(config: Optional[BufferXConfig], device: Any, weights: Optional[str]) -> BufferX:
    cfg = config if config is not None else BufferXConfig()
    dev = "auto" if device is None else str(device)
    return _cached_registrar(cfg.model_dump_json(), dev, None if weights is None else str(weights))


def to_registration_result(
    result: BufferXResult,
    source: Any,
    target: Any,
    max_correspondence_distance: Optional[float] = None,
    measure: bool = True,
) -> reg.RegistrationResult:
    """An Open3D ``RegistrationResult`` whose fitness, inlier RMSE and correspondences are measured
    on the caller's clouds under the found (refined) transformation (Open3D's ``evaluate_registration``), within
    ``max_correspondence_distance`` (default: ``result.inlier_distance``, 1.5 bootstrapped voxels).

    A failed registration (``result.success`` False, among them a pose refused as ``'ambiguous'``: a far rival is
    supported and fits about as well) gives identity with fitness 0 and no correspondences.

    ``measure=False``: no pass over the inputs (on 125k-point LiDAR scans about 65 ms); the fitness and inlier RMSE
    are the ones BUFFER-X measured after refinement (Open3D's definitions, on its voxel grids at
    ``result.inlier_distance``) and the correspondence set is empty. For callers that read only the pose and
    whether there is one (the pipelines' odometry rescue and loop closures, which refine and score the pose
    themselves).
    """
    if not result.success:
        return reg.RegistrationResult()
    if not measure:
        out = reg.RegistrationResult()
        out.transformation = np.asarray(result.transformation, dtype=np.float64)
        out.fitness, out.inlier_rmse = float(result.fitness), float(result.inlier_rmse)
        return out
    dist = max_correspondence_distance if max_correspondence_distance is not None else result.inlier_distance
    src = source if isinstance(source, o3d.geometry.PointCloud) else to_open3d(as_points(source, "source"))
    tgt = target if isinstance(target, o3d.geometry.PointCloud) else to_open3d(as_points(target, "target"))
    return reg.evaluate_registration(src, tgt, float(dist), result.transformation)


def registration_bufferx(
    source: Any,
    target: Any,
    *,
    config: Optional[BufferXConfig] = None,
    device: Union[str, torch.device, None] = None,
    weights: Optional[str] = None,
) -> reg.RegistrationResult:
    """Register ``source`` onto ``target`` with BUFFER-X: no voxel size, radius or threshold to choose.

    Clouds may be ``o3d.geometry.PointCloud`` or ``(N, 3)`` numpy arrays. Returns an Open3D
    ``RegistrationResult``: ``transformation`` maps source into the target frame; ``fitness`` and
    ``inlier_rmse`` are measured on the inputs within 1.5 voxels. When no pose can be trusted the
    result is identity with ``fitness == 0``, also when the best pose does not beat a far rival by the margin
    success needs (``cause`` 'ambiguous', docs/success-flag.md); use :class:`bufferx_o3d.pipeline.BufferX` for the
    reason, the runner-up and per-stage timings.
    """
    result = _registrar(config, device, weights).register(source, target)
    return to_registration_result(result, source, target)


def compute_bufferx_feature(
    pcd: Any,
    *,
    voxel_size: Optional[float] = None,
    radius: Optional[float] = None,
    scale: str = "middle",
    config: Optional[BufferXConfig] = None,
    device: Union[str, torch.device, None] = None,
    weights: Optional[str] = None,
    viewpoint: Optional[Sequence[float]] = None,
) -> tuple[o3d.geometry.PointCloud, reg.Feature]:
    """BUFFER-X descriptors of one cloud, as a replacement for ``compute_fpfh_feature``.

    Returns ``(keypoints, feature)``: an ``o3d.geometry.PointCloud`` of FPS keypoints and an
    ``o3d.pipelines.registration.Feature`` with one D-dim column per keypoint (Open3D's layout,
    ``feature.data`` is ``(D, K)``). Pass both clouds' keypoints and features to Open3D's
    ``registration_ransac_based_on_feature_matching``. ``voxel_size`` and ``radius`` default to
    geometric bootstrapping on this cloud alone (``scale`` picks global / middle / local); give
    the same values for both clouds of a pair, e.g. from :func:`bufferx_o3d.bootstrapping.estimate`
    on the pair. ``viewpoint`` is the sensor position (default: the origin, as for sensor-frame scans,
    or the cloud's centre when the origin is far outside the cloud). Give Open3D's RANSAC
    :func:`matching_distance` of the two keypoint clouds as its distance, not a multiple of a voxel size.
    """
    registrar = _registrar(config, device, weights)
    cfg = registrar.config
    rng = np.random.default_rng(cfg.seed)
    cloud = prepare_cloud(pcd, "pcd", cfg.max_points, rng, viewpoint)
    centred, mu = cloud.points, cloud.mean
    if voxel_size is None or radius is None:
        boot = estimate(centred, centred, cfg.bootstrapping, rng)
        refusal = diagnose(
            centred, centred, cfg, boot.voxel_size, boot.radii, (boot.larger_voxelized,) * 2, ("pcd",) * 2
        )
        if refusal is not None:
            raise RefusalError(refusal)
        voxel_size = boot.voxel_size if voxel_size is None else voxel_size
        if scale not in boot.radii:
            raise ValueError(f"scale must be one of {sorted(boot.radii)}, got {scale!r}")
        radius = boot.radii[scale] if radius is None else radius
        gravity = boot.gravity_aligned
    else:
        gravity = False
    if voxel_size <= 0 or radius <= 0:
        raise ValueError(f"voxel_size and radius must be positive, got {voxel_size} and {radius}")
    down = voxel_down(centred, float(voxel_size), voxel_order=True)
    feats = registrar.compute_features(down, float(radius), scale, rng, gravity, cloud.viewpoint, {})
    keypoints = to_open3d(feats.keypoints + mu)
    feature = reg.Feature()
    feature.data = feats.descriptors.cpu().numpy().astype(np.float64).T
    return keypoints, feature


def matching_distance(source_keypoints: Any, target_keypoints: Any, *, config: Optional[BufferXConfig] = None) -> float:
    """The ``max_correspondence_distance`` to give Open3D's RANSAC on BUFFER-X features.

    ``source_keypoints`` / ``target_keypoints``: the keypoint clouds :func:`compute_bufferx_feature` returned. FPS
    keypoints of two clouds are sampled independently, so a true match sits up to about half a keypoint spacing
    from its partner: the distance is ``config.matching.spacing_factor`` (0.5) x the larger of the two clouds'
    keypoint spacings (median distance to the nearest other keypoint), as BUFFER-X's own solver uses. Open3D's
    tutorial distance of 1.5 voxels is far below that spacing on LiDAR scans, where RANSAC then finds nothing or
    a wrong pose.
    """
    cfg = config if config is not None else BufferXConfig()
    spacing = max(
        keypoint_spacing(as_points(source_keypoints, "source_keypoints", 2)),
        keypoint_spacing(as_points(target_keypoints, "target_keypoints", 2)),
    )
    if not spacing > 0:
        raise ValueError("the keypoints coincide: no matching distance can be derived from their spacing")
    return float(cfg.matching.spacing_factor * spacing)


def registration_bufferx_based_on_feature_matching(
    source: Any,
    target: Any,
    source_feature: Optional[reg.Feature] = None,
    target_feature: Optional[reg.Feature] = None,
    mutual_filter: bool = True,
    max_correspondence_distance: Optional[float] = None,
    estimation_method: Optional[reg.TransformationEstimation] = None,
    ransac_n: int = 3,
    checkers: Optional[list] = None,
    criteria: Optional[reg.RANSACConvergenceCriteria] = None,
    *,
    config: Optional[BufferXConfig] = None,
    device: Union[str, torch.device, None] = None,
    weights: Optional[str] = None,
) -> reg.RegistrationResult:
    """Open3D's ``registration_ransac_based_on_feature_matching`` signature, BUFFER-X inside.

    * With ``source_feature`` / ``target_feature`` given (e.g. from :func:`compute_bufferx_feature`,
      ``source`` / ``target`` being the returned keypoint clouds) this is feature matching followed
      by Open3D RANSAC with your parameters (``max_correspondence_distance`` is required then).
    * With features left ``None`` it runs the full BUFFER-X pipeline (multi-scale features,
      hierarchical inlier search) on ``source`` / ``target``; ``criteria.max_iteration`` and
      ``max_correspondence_distance`` (evaluation distance of the result) are honoured when given;
      the matching is always mutual and the solver is the one in ``config.matching``.
    """
    if (source_feature is None) != (target_feature is None):
        raise ValueError("give both source_feature and target_feature, or neither")
    if source_feature is not None:
        if max_correspondence_distance is None:
            raise ValueError("max_correspondence_distance is required when features are given")
        src = source if isinstance(source, o3d.geometry.PointCloud) else to_open3d(as_points(source, "source"))
        tgt = target if isinstance(target, o3d.geometry.PointCloud) else to_open3d(as_points(target, "target"))
        for name, cloud, feat in (("source", src, source_feature), ("target", tgt, target_feature)):
            if feat.num() != len(cloud.points):
                raise ValueError(
                    f"{name}_feature has {feat.num()} columns but the {name} cloud has {len(cloud.points)} points"
                )
        return reg.registration_ransac_based_on_feature_matching(
            src,
            tgt,
            source_feature,
            target_feature,
            mutual_filter,
            float(max_correspondence_distance),
            estimation_method or reg.TransformationEstimationPointToPoint(False),
            ransac_n,
            checkers
            or [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(float(max_correspondence_distance)),
            ],
            criteria or reg.RANSACConvergenceCriteria(100000, 0.999),
        )
    cfg = (config if config is not None else BufferXConfig()).model_copy(deep=True)
    if criteria is not None:
        cfg.matching.ransac_iterations = int(criteria.max_iteration)
        cfg.matching.ransac_confidence = float(min(criteria.confidence, 0.999999))
    result = _registrar(cfg, device, weights).register(source, target)
    return to_registration_result(result, source, target, max_correspondence_distance)
