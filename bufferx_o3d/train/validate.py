"""Validation of trained networks on held-out pairs, next to Open3D's FPFH + RANSAC.

* matching: keypoints by FPS on each voxelized cloud (as at test time), middle-scale patches,
  mutual nearest descriptors; the inlier ratio is the share of mutual matches whose source
  keypoint lands within ``2 voxels`` of its partner under the ground truth. The same keypoints
  are matched with FPFH for comparison. The yaw accuracy is the share of those inlier matches
  (reference axes agreeing) whose 3DCCN offset is within one sector of d*.
* registration: success rate of the full pipeline and of FPFH + RANSAC (Open3D tutorial recipe)
  at each of several voxel sizes, on the same pairs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np
import open3d as o3d
import torch

from ..bootstrapping import estimate
from ..config import BufferXConfig
from ..datasets.base import RegistrationPair
from ..fpfh import compute_fpfh, registration_fpfh_ransac
from ..inlier_search import estimate_yaw_offsets, mutual_matching
from ..io import as_points
from ..metrics import score_registration
from ..networks import BufferXNet
from ..pipeline import BufferX, select_maps
from ..sampling import keypoint_spacing, nearest_neighbours, voxel_down
from ..transforms import rotation_error, transform_points, translation_error
from .data import GroundTruthPair, gt_yaw_offset
from .losses import circular_difference

reg = o3d.pipelines.registration


def _fpfh(points: np.ndarray, voxel: float) -> np.ndarray:
    """FPFH descriptors of ``points`` as ``(N, 33)`` rows."""
    return np.asarray(compute_fpfh(points, voxel)[1].data).T.copy()


def _inlier_ratio(kp_p: np.ndarray, kp_q: np.ndarray, T_gt: np.ndarray, tol: float) -> float:
    if len(kp_p) == 0:
        return 0.0
    return float((np.linalg.norm(transform_points(T_gt, kp_p) - kp_q, axis=1) < tol).mean())


@torch.no_grad()
def matching_metrics(
    net: BufferXNet,
    config: BufferXConfig,
    source: Any,
    target: Any,
    T_gt: np.ndarray,
    num_keypoints: int = 1000,
    tolerance_voxels: float = 2.0,
    fpfh_voxel: Optional[float] = None,
    seed: int = 0,
    spacing_tolerance: bool = False,
) -> dict[str, float]:
    """Inlier ratio of BUFFER-X descriptors and of FPFH on the same keypoints, and the 3DCCN yaw accuracy.

    A match is an inlier within ``tolerance_voxels`` bootstrapped voxels; with ``spacing_tolerance``, within the
    larger of that and half the keypoint spacing (the pipeline's matching distance: keypoints of two scans are
    sampled independently), which is what sparse LiDAR scans with approximate poses need.
    FPFH is computed on the cloud voxelized at ``fpfh_voxel`` (default: the bootstrapped voxel)
    with Open3D's radii (2 and 5 voxels); each keypoint takes the feature of its nearest point.
    """
    src, tgt = as_points(source, "source", 16), as_points(target, "target", 16)
    T_gt = np.asarray(T_gt, dtype=np.float64)
    rng = np.random.default_rng(seed)
    mu_s, mu_t = src.mean(0), tgt.mean(0)
    # Ground truth between the centred frames.
    T_c = T_gt.copy()
    T_c[:3, 3] = T_gt[:3, :3] @ mu_s + T_gt[:3, 3] - mu_t
    cfg = config.model_copy(update={"patch": config.patch.model_copy(update={"num_keypoints": num_keypoints})})
    boot = estimate(src - mu_s, tgt - mu_t, cfg.bootstrapping, rng)
    v = boot.voxel_size
    sv, tv = voxel_down(src - mu_s, v), voxel_down(tgt - mu_t, v)
    model = BufferX(cfg, device=next(net.parameters()).device, network=net)
    r = boot.radii["middle"]
    fp = model.compute_features(sv, r, "middle", rng, boot.gravity_aligned, -mu_s, {})
    fq = model.compute_features(tv, r, "middle", rng, boot.gravity_aligned, -mu_t, {})
    ip, iq = (x.cpu().numpy() for x in mutual_matching(fp.descriptors, fq.descriptors))
    tol = tolerance_voxels * v
    if spacing_tolerance:
        tol = max(tol, 0.5 * keypoint_spacing(fp.keypoints))
    hit = np.linalg.norm(transform_points(T_c, fp.keypoints[ip]) - fq.keypoints[iq], axis=1) < tol
    # Yaw accuracy on the correct matches whose reference axes agree.
    d_star, agree = gt_yaw_offset(
        fp.rotations[ip[hit]].numpy(), fq.rotations[iq[hit]].numpy(), T_c[:3, :3], cfg.patch.sectors
    )
    yaw_acc = float("nan")
    if hit.any():
        with model._autocast():
            # the maps live on the network's device; index them with an index on that device
            d = (
                estimate_yaw_offsets(
                    net,
                    select_maps(fp.maps, torch.from_numpy(ip[hit]).to(fp.maps.device)),
                    select_maps(fq.maps, torch.from_numpy(iq[hit]).to(fq.maps.device)),
                )
                .float()
                .cpu()
            )
        good = agree > 0.95
        if good.any():
            err = circular_difference(d[torch.from_numpy(good)], torch.from_numpy(d_star[good]), cfg.patch.sectors)
            yaw_acc = float((err.abs() < 1.0).float().mean())
    # FPFH on the same keypoints (nearest voxel point of each keypoint carries its feature).
    fv = v if fpfh_voxel is None else fpfh_voxel
    sf, tf = voxel_down(src - mu_s, fv), voxel_down(tgt - mu_t, fv)
    fs, ft = _fpfh(sf, fv), _fpfh(tf, fv)
    ks = nearest_neighbours(sf, fp.keypoints)[0][:, 0]
    kt = nearest_neighbours(tf, fq.keypoints)[0][:, 0]
    jp, jq = (x.numpy() for x in mutual_matching(_unit(fs[ks]), _unit(ft[kt])))
    # Upper bound for any descriptor: share of source keypoints with some target keypoint within tol.
    gap = nearest_neighbours(fq.keypoints, transform_points(T_c, fp.keypoints))[1][:, 0]
    return {
        "voxel_size": v,
        "tolerance": tol,
        "keypoint_repeatability": float((gap < tol).mean()),
        "radius": r,
        "num_matches": int(len(ip)),
        "inlier_ratio": float(hit.mean()) if len(ip) else 0.0,
        "yaw_accuracy": yaw_acc,
        "fpfh_num_matches": int(len(jp)),
        "fpfh_inlier_ratio": _inlier_ratio(fp.keypoints[jp], fq.keypoints[jq], T_c, tol),
    }


def _unit(f: np.ndarray) -> torch.Tensor:
    t = torch.from_numpy(f).float()
    return t / t.norm(dim=1, keepdim=True).clamp_min(1e-12)


def fpfh_ransac_pose(source: np.ndarray, target: np.ndarray, voxel: float, seed: int = 0) -> np.ndarray:
    """:func:`bufferx_o3d.fpfh.registration_fpfh_ransac` at ``voxel`` (mutual filter, inliers within 1.5 voxels,
    100k iterations): the 4x4 source-to-target estimate."""
    return np.asarray(registration_fpfh_ransac(source, target, voxel, seed=seed).transformation)


def success_rate(
    register: Callable[[np.ndarray, np.ndarray], np.ndarray],
    pairs: Sequence[GroundTruthPair],
    rte: float,
    rre: float,
) -> dict[str, Any]:
    """Share of ``pairs`` that ``register`` (source, target -> 4x4) solves within RTE/RRE, with errors and time."""
    if not pairs:
        raise ValueError("no pairs to evaluate")
    errors, t0 = [], time.perf_counter()
    for p in pairs:
        T = register(p.source, p.target)
        errors.append((translation_error(T, p.T_gt), rotation_error(T, p.T_gt)))
    ok = [e[0] < rte and e[1] < rre for e in errors]
    return {
        "success_rate": float(np.mean(ok)),
        "n": len(pairs),
        "errors": [[round(a, 4), round(b, 3)] for a, b in errors],
        "seconds_per_pair": (time.perf_counter() - t0) / len(pairs),
    }


def compare_registration(
    model: BufferX,
    pairs: Sequence[GroundTruthPair],
    rte: float,
    rre: float,
    fpfh_voxels: Sequence[float],
    log: Optional[Callable[[str], None]] = None,
) -> dict[str, Any]:
    """BUFFER-X next to FPFH + RANSAC at each voxel in ``fpfh_voxels`` (and the best of them) on ``pairs``."""
    out: dict[str, Any] = {"bufferx": success_rate(lambda s, t: model.register(s, t).transformation, pairs, rte, rre)}
    if log:
        log(f"bufferx: {out['bufferx']['success_rate']:.3f}")
    fpfh = {}
    for v in fpfh_voxels:
        fpfh[f"{v:g}"] = success_rate(lambda s, t, v=v: fpfh_ransac_pose(s, t, v), pairs, rte, rre)
        if log:
            log(f"fpfh voxel {v:g}: {fpfh[f'{v:g}']['success_rate']:.3f}")
    best = max(fpfh, key=lambda k: fpfh[k]["success_rate"])
    out["fpfh"] = fpfh
    out["fpfh_best_voxel"] = float(best)
    out["fpfh_best_success_rate"] = fpfh[best]["success_rate"]
    return out


def real_sample_report(model: BufferX, pair: RegistrationPair) -> dict[str, Any]:
    """One real sample (:func:`~bufferx_o3d.datasets.samples.load_shared_samples`): the matching figures of
    :func:`matching_metrics` at the bootstrapped voxel (inliers within half the keypoint spacing or 2 voxels), and the registration of ``model`` under the pair's
    criteria (RTE, RRE, success, inliers, time)."""
    t0 = time.perf_counter()
    res = model.register(pair.source, pair.target)
    seconds = time.perf_counter() - t0
    score = score_registration(res.transformation, pair.T_gt, pair.criteria, pair.info)
    return {
        "matching": matching_metrics(
            model.net, model.config, pair.source, pair.target, pair.T_gt, spacing_tolerance=True
        ),
        "registration": {
            "success": score.success,
            "rte": round(score.rte, 4),
            "rre": round(score.rre, 3),
            "criteria": pair.criteria.describe(),
            "num_inliers": res.num_inliers,
            "seconds": round(seconds, 2),
        },
    }


@dataclass
class HeldOutPair:
    """A validation pair with its ground truth and the preset's success thresholds."""

    source: np.ndarray
    target: np.ndarray
    T_gt: np.ndarray
    rte: float
    rre: float


def held_out_pairs(preset: str, seeds: Sequence[int], per_seed: int, cache: Optional[Path] = None) -> list[HeldOutPair]:
    """``per_seed`` simulator pairs for each seed, read from ``cache/seedNNNNN.npz`` when there, else made (and stored)."""
    from ..sim import generate_pairs

    out = []
    for seed in seeds:
        f = None if cache is None else Path(cache) / f"seed{seed:05d}.npz"
        if f is None or not f.exists():
            pairs = generate_pairs(preset, per_seed, seed=seed)
            blob = {f"{k}_{i}": getattr(p, k) for i, p in enumerate(pairs) for k in ("source", "target", "T_gt")}
            blob["criteria"] = np.array([pairs[0].criteria["rte"], pairs[0].criteria["rre"]])
            if f is not None:
                f.parent.mkdir(parents=True, exist_ok=True)
                np.savez(f, **blob)
        else:
            with np.load(f) as z:
                blob = {k: z[k] for k in z.files}
        rte, rre = (float(x) for x in blob["criteria"])
        for i in range(per_seed):
            if f"source_{i}" in blob:
                out.append(HeldOutPair(blob[f"source_{i}"], blob[f"target_{i}"], blob[f"T_gt_{i}"], rte, rre))
    return out
