"""Training data: matched patch pairs with their ground-truth yaw, from point cloud pairs with a known pose.

For one pair ``(source, target, T_gt)`` (``T_gt`` maps source into the target frame) the target is
given a random SO(3) rotation about its sensor origin (``T_gt`` follows), both clouds get a little
noise and are voxelized at the bootstrapped voxel size; farthest point samples of the source whose
ground-truth position has a target point within ``match_voxels`` voxels become keypoints ``p``,
that nearest target point becomes ``q``. Both patches use the same radius, drawn uniformly from
``[2/3 r, 4/3 r]`` around the middle-scale radius ``r`` (patch distribution augmentation). The
ground-truth yaw offset of a pair is read from ``R_q R_gt R_p^T`` (a rotation about z when both
reference axes agree): ``d* = yaw / (2 pi / W) mod W``.

Pairs are written to ``.npz`` shards (float16 points) so that training never waits on ray casting;
:func:`load_shards` reads a folder of them back as one :class:`PatchPairs`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Callable, Iterable, Optional, Protocol, Sequence, Union

import numpy as np
import torch

from ..bootstrapping import estimate
from ..config import BufferXConfig
from ..io import as_points
from ..patch_embedder import extract_patches
from ..sampling import farthest_point_sampling, nearest_neighbours, voxel_down
from ..transforms import transform_points


class GroundTruthPair(Protocol):
    """Anything with a source cloud, a target cloud and the source-to-target pose."""

    source: np.ndarray
    target: np.ndarray
    T_gt: np.ndarray


@dataclass
class PatchPairs:
    """``K`` matched patch pairs (arrays share the first axis)."""

    source: np.ndarray  # (K, N_patch, 3) float16, normalized local frame of p
    target: np.ndarray  # (K, N_patch, 3) float16, normalized local frame of q
    yaw: np.ndarray  # (K,) float32, d* in sectors, in [0, W)
    axis_agreement: np.ndarray  # (K,) float32, cosine between the two reference axes after alignment
    keypoints: np.ndarray  # (K, 3) float32, p in the source frame (to mask false negatives)
    radius: np.ndarray  # (K,) float32, patch radius in metres
    pair_id: np.ndarray  # (K,) int64, which cloud pair each patch pair came from

    def __len__(self) -> int:
        return len(self.yaw)

    def subset(self, index: np.ndarray) -> "PatchPairs":
        return PatchPairs(**{f.name: getattr(self, f.name)[index] for f in fields(self)})

    @staticmethod
    def concatenate(parts: Sequence["PatchPairs"]) -> "PatchPairs":
        if not parts:
            raise ValueError("no patch pairs to concatenate")
        return PatchPairs(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(PatchPairs)})


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A rotation matrix drawn uniformly from SO(3) (unit quaternion from a 4-D Gaussian)."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def gt_yaw_offset(
    rot_p: np.ndarray, rot_q: np.ndarray, rotation_gt: np.ndarray, sectors: int
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth yaw offset ``d*`` (sectors, in [0, W)) and axis agreement of matched patches.

    ``rot_p``/``rot_q`` (K, 3, 3) take source/target offsets into the patches' local frames;
    ``rotation_gt`` (3, 3) maps source into target. The relative rotation between the local frames
    is ``R_q R_gt R_p^T``; its (2, 2) entry is the cosine between the reference axes (1 when they
    agree, and then the rotation is a pure yaw).
    """
    rel = np.einsum("kij,jl,kml->kim", rot_q, rotation_gt, rot_p)
    yaw = np.arctan2(rel[:, 1, 0], rel[:, 0, 0])
    d = np.mod(yaw / (2 * np.pi / sectors), sectors)
    return d.astype(np.float32), rel[:, 2, 2].astype(np.float32)


def rotate_about_z(points: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """Rotate patches (B, N, 3) by ``angle`` (B,) radians about their z axis."""
    c, s = torch.cos(angle)[:, None], torch.sin(angle)[:, None]
    x, y, z = points.unbind(-1)
    return torch.stack((c * x - s * y, s * x + c * y, z), dim=-1)


def extract_patch_pairs(
    source: np.ndarray,
    target: np.ndarray,
    T_gt: np.ndarray,
    config: BufferXConfig,
    rng: np.random.Generator,
    num_keypoints: int = 128,
    radius_range: tuple[float, float] = (2 / 3, 4 / 3),
    radius_groups: int = 4,
    noise_voxels: float = 0.1,
    match_voxels: float = 1.5,
    rotate_target: bool = True,
    pair_id: int = 0,
) -> PatchPairs:
    """Matched patch pairs of one ground-truth pair (see the module docstring).

    ``radius_groups`` radii are drawn per pair, each shared by a slice of the keypoints. Returns
    an empty :class:`PatchPairs` when the clouds have no overlap at ``match_voxels``.
    """
    source = as_points(source, "source", min_points=16)
    target = as_points(target, "target", min_points=16)
    T_gt = np.asarray(T_gt, dtype=np.float64)
    if T_gt.shape != (4, 4):
        raise ValueError(f"T_gt must be a 4x4 matrix, got shape {T_gt.shape}")
    if num_keypoints < 1 or radius_groups < 1:
        raise ValueError("num_keypoints and radius_groups must be positive")
    if not 0 < radius_range[0] <= radius_range[1]:
        raise ValueError(f"radius_range must be 0 < lo <= hi, got {radius_range}")
    if rotate_target:
        R_aug = random_rotation(rng)
        target = target @ R_aug.T
        T_gt = np.block([[R_aug, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]) @ T_gt
    boot = estimate(source - source.mean(0), target - target.mean(0), config.bootstrapping, rng)
    voxel = boot.voxel_size
    src = voxel_down(source + rng.normal(scale=noise_voxels * voxel, size=source.shape), voxel)
    tgt = voxel_down(target + rng.normal(scale=noise_voxels * voxel, size=target.shape), voxel)
    R = T_gt[:3, :3]
    candidates = farthest_point_sampling(src, 4 * num_keypoints, rng)
    nn_idx, nn_dist = (a[:, 0] for a in nearest_neighbours(tgt, transform_points(T_gt, candidates)))
    ok = np.flatnonzero(nn_dist < match_voxels * voxel)
    ok = rng.permutation(ok)[:num_keypoints]
    if len(ok) == 0:
        return _empty(config.patch.num_patch_points)
    kp_p, kp_q = candidates[ok], tgt[nn_idx[ok]]
    r_mid = boot.radii["middle"]
    parts = []
    for group in np.array_split(np.arange(len(ok)), min(radius_groups, len(ok))):
        radius = float(r_mid * rng.uniform(*radius_range))
        pp = extract_patches(src, kp_p[group], radius, config.patch, rng, boot.gravity_aligned)
        pq = extract_patches(tgt, kp_q[group], radius, config.patch, rng, boot.gravity_aligned)
        d, agree = gt_yaw_offset(pp.rotations.numpy(), pq.rotations.numpy(), R, config.patch.sectors)
        parts.append(
            PatchPairs(
                source=pp.points.numpy().astype(np.float16),
                target=pq.points.numpy().astype(np.float16),
                yaw=d,
                axis_agreement=agree,
                keypoints=kp_p[group].astype(np.float32),
                radius=np.full(len(group), radius, dtype=np.float32),
                pair_id=np.full(len(group), pair_id, dtype=np.int64),
            )
        )
    return PatchPairs.concatenate(parts)


def _empty(num_points: int) -> PatchPairs:
    return PatchPairs(
        source=np.zeros((0, num_points, 3), np.float16),
        target=np.zeros((0, num_points, 3), np.float16),
        yaw=np.zeros(0, np.float32),
        axis_agreement=np.zeros(0, np.float32),
        keypoints=np.zeros((0, 3), np.float32),
        radius=np.zeros(0, np.float32),
        pair_id=np.zeros(0, np.int64),
    )


def data_version() -> str:
    """A short hash of the code that decides a shard's content: the simulator package and this module.

    Stored in every shard (:func:`shard_meta`) so that a checkpoint can say which simulator made its
    training data, and a mixed cache is visible instead of silent.
    """
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for f in sorted((root / "sim").rglob("*.py")) + [Path(__file__).resolve()]:
        digest.update(f.relative_to(root).as_posix().encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()[:12]


def save_shard(pairs: PatchPairs, path: Union[str, os.PathLike], meta: Optional[dict] = None) -> Path:
    """Write ``pairs`` to ``path`` (.npz) atomically, so a reader never sees half a shard; ``meta``
    (JSON-ready: preset, seed, data version) goes along and :func:`shard_meta` reads it back."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    extra = {"meta_json": np.array(json.dumps(meta))} if meta is not None else {}
    np.savez(tmp, **{f.name: getattr(pairs, f.name) for f in fields(pairs)}, **extra)
    os.replace(tmp, path)
    return path


def shard_meta(path: Union[str, os.PathLike]) -> dict:
    """The metadata :func:`save_shard` stored with a shard (``{}`` for shards written without it)."""
    with np.load(path) as z:
        return json.loads(str(z["meta_json"])) if "meta_json" in z.files else {}


def load_shards(folder: Union[str, os.PathLike], pattern: str = "*.npz") -> PatchPairs:
    """All shards of ``folder`` (matching ``pattern``, temporary files excluded) as one :class:`PatchPairs`."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"patch-pair cache folder not found: {folder}")
    files = sorted(p for p in folder.glob(pattern) if not p.name.endswith(".tmp.npz"))
    if not files:
        raise FileNotFoundError(f"no patch-pair shards ({pattern}) in {folder}; build them with build_shards")
    return PatchPairs.concatenate([read_shard(f) for f in files])


def read_shard(path: Union[str, os.PathLike]) -> PatchPairs:
    """One shard written by :func:`save_shard`."""
    with np.load(path) as z:
        missing = [f.name for f in fields(PatchPairs) if f.name not in z.files]
        if missing:
            raise ValueError(f"{path}: not a patch-pair shard (missing {', '.join(missing)})")
        return PatchPairs(**{f.name: z[f.name] for f in fields(PatchPairs)})


def build_shards(
    pairs: Sequence[GroundTruthPair],
    folder: Union[str, os.PathLike],
    name: str,
    config: BufferXConfig,
    seed: int,
    num_keypoints: int = 128,
    pair_ids: Optional[Sequence[int]] = None,
    meta: Optional[dict] = None,
) -> Path:
    """Extract patch pairs from every pair in ``pairs`` into one shard ``folder/name.npz``.

    ``pair_ids`` (default 0, 1, ...) tags each pair's patches; equal ids mark the same clouds.
    ``meta`` is stored with the shard (:func:`shard_meta`).
    """
    ids = list(range(len(pairs))) if pair_ids is None else list(pair_ids)
    if len(ids) != len(pairs):
        raise ValueError(f"{len(pairs)} pairs but {len(ids)} pair ids")
    rng = np.random.default_rng(seed)
    parts = [
        extract_patch_pairs(p.source, p.target, p.T_gt, config, rng, num_keypoints=num_keypoints, pair_id=i)
        for p, i in zip(pairs, ids)
    ]
    parts = [p for p in parts if len(p)]
    if not parts:
        raise ValueError(f"shard {name}: no pair had overlapping keypoints")
    return save_shard(PatchPairs.concatenate(parts), Path(folder) / f"{name}.npz", meta)


def sample_batch(
    data: PatchPairs, batch_size: int, sectors: int, rng: np.random.Generator, random_yaw: bool = True
) -> dict[str, torch.Tensor]:
    """A random batch as float32 tensors; with ``random_yaw`` the target patch gets an extra random
    rotation about z (SO(2) augmentation) and ``yaw`` (d*, sectors) is updated to match."""
    if len(data) == 0:
        raise ValueError("cannot sample a batch from an empty patch-pair set")
    idx = np.sort(rng.choice(len(data), size=min(batch_size, len(data)), replace=False))
    sub = data.subset(idx)
    tgt = torch.from_numpy(sub.target.astype(np.float32))
    yaw = torch.from_numpy(sub.yaw.astype(np.float32))
    if random_yaw:
        extra = torch.from_numpy(rng.uniform(0.0, 2 * math.pi, size=len(idx)).astype(np.float32))
        tgt = rotate_about_z(tgt, extra)
        yaw = torch.remainder(yaw + extra / (2 * math.pi / sectors), sectors)
    return {
        "source": torch.from_numpy(sub.source.astype(np.float32)),
        "target": tgt,
        "yaw": yaw,
        "axis_agreement": torch.from_numpy(sub.axis_agreement),
        "keypoints": torch.from_numpy(sub.keypoints),
        "radius": torch.from_numpy(sub.radius),
        "pair_id": torch.from_numpy(sub.pair_id),
    }


def _pair_id(preset: str, seed: int, index: int) -> int:
    """A pair id unique across presets and seeds (mixture caches put many presets in one folder)."""
    from ..sim.presets import list_presets

    names = list_presets()
    code = names.index(preset) + 1 if preset in names else 0
    return (code * 100_000 + int(seed)) * 1000 + index


def build_sim_cache(
    preset: str,
    seeds: Iterable[int],
    folder: Union[str, os.PathLike],
    config: BufferXConfig,
    pairs_per_seed: int = 4,
    num_keypoints: int = 128,
    repeats: int = 2,
    on_shard: Optional[Callable[[Path], None]] = None,
    split: str = "train",
) -> list[Path]:
    """One shard per simulator seed: ``pairs_per_seed`` pairs, each extracted ``repeats`` times with
    fresh augmentation. Shards already on disk are kept, so an interrupted build resumes; a seed the
    simulator fails on is skipped with a warning (and left out of the returned list).

    Every seed must belong to ``split`` of the seed plan (:mod:`bufferx_o3d.seeds`): ``"train"`` for
    training shards, ``"tuning"`` for validation shards; test seeds are refused for both.
    """
    from ..seeds import check_seeds
    from ..sim import generate_pairs

    if split not in ("train", "tuning"):
        raise ValueError(f"a patch-pair cache holds train or tuning seeds, not {split!r}")
    seeds = check_seeds(seeds, split, f"the {split} patch-pair cache")
    written = []
    for seed in seeds:
        path = Path(folder) / f"{preset}_seed{seed:05d}.npz"
        if not path.exists():
            try:
                pairs = generate_pairs(preset, pairs_per_seed, seed=seed)
            except (RuntimeError, ValueError) as exc:  # a scene the simulator cannot make: skip its seed
                warnings.warn(f"{preset} seed {seed} skipped: {str(exc).splitlines()[0][:200]}", stacklevel=2)
                continue
            repeated = [p for p in pairs for _ in range(repeats)]
            build_shards(
                repeated,
                folder,
                path.stem,
                config,
                seed=seed,
                num_keypoints=num_keypoints,
                pair_ids=[_pair_id(preset, seed, i // repeats) for i in range(len(repeated))],
                meta={
                    "preset": preset,
                    "seed": int(seed),
                    "split": split,
                    "pairs": len(pairs),
                    "repeats": repeats,
                    "num_keypoints": num_keypoints,
                    "data_version": data_version(),
                },
            )
            if on_shard is not None:
                on_shard(path)
        written.append(path)
    return written
