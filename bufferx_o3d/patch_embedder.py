"""Sec. 4.2 multi-scale patch embedder: patches, local reference axes, normalization, spherical voxelization.

A patch is the set of ``N_patch`` points within radius ``r`` of a keypoint. It is centred on the
keypoint, rotated so that its local reference axis (PCA v3, or gravity) becomes +z, and divided by
``r`` so that every patch, at every scale and in every dataset, lies in the unit ball.
The spherical voxelization then bins each point into a (radial x elevation x azimuth) cell and
expresses it relative to its cell centre in a frame turned by the cell's azimuth; rotating a
patch about z by k sectors therefore moves every point to the cell k sectors on with identical
local coordinates, which makes the cylindrical maps built on top exactly SO(2)-equivariant.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch

from .config import PatchConfig
from .sampling import RadiusIndex


@dataclass
class Patches:
    """Normalized patches of one cloud at one scale.

    Each patch's first ``distinct`` slots hold distinct points and the others repeat them: a patch with
    ``c < N_patch`` neighbours repeats them cyclically, a larger one holds ``N_patch`` random draws, distinct ones
    first (:meth:`~bufferx_o3d.sampling.RadiusIndex.ball_query`).
    """

    points: torch.Tensor  # (B, N_patch, 3) in the local frame, divided by the radius
    rotations: torch.Tensor  # (B, 3, 3) R_p: local = R_p (x - keypoint)
    keypoints: np.ndarray  # (B, 3) in the cloud's frame
    counts: np.ndarray  # (B,) neighbours found in the ball
    distinct: np.ndarray  # (B,) distinct points among the slots, which come first
    radius: float


def rotation_to_z(axis: torch.Tensor) -> torch.Tensor:
    """Rodrigues rotations taking each unit vector ``axis`` (B, 3) onto +z (Sec. 4.3)."""
    axis = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    z = torch.zeros_like(axis)
    z[:, 2] = 1.0
    n = torch.cross(axis, z, dim=-1)
    s = n.norm(dim=-1)  # sin(theta)
    c = axis[:, 2]  # cos(theta)
    k = n / s.clamp_min(1e-12)[:, None]
    kx = torch.zeros(axis.shape[0], 3, 3, dtype=axis.dtype, device=axis.device)
    kx[:, 0, 1], kx[:, 0, 2] = -k[:, 2], k[:, 1]
    kx[:, 1, 0], kx[:, 1, 2] = k[:, 2], -k[:, 0]
    kx[:, 2, 0], kx[:, 2, 1] = -k[:, 1], k[:, 0]
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device).expand_as(kx)
    r = eye + s[:, None, None] * kx + (1 - c)[:, None, None] * (kx @ kx)
    # axis == -z: rotate by pi about x; axis == +z: identity
    flip = (s < 1e-9) & (c < 0)
    if flip.any():
        r[flip] = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=axis.dtype, device=axis.device))
    same = (s < 1e-9) & (c >= 0)
    if same.any():
        r[same] = torch.eye(3, dtype=axis.dtype, device=axis.device)
    return r


def local_reference_axes(offsets: torch.Tensor, keypoints: torch.Tensor, viewpoint: torch.Tensor) -> torch.Tensor:
    """PCA v3 of each patch (B, N, 3 offsets from the keypoint), flipped to face the viewpoint."""
    cov = (offsets.transpose(1, 2) @ offsets).double() / offsets.shape[1]
    _, vecs = torch.linalg.eigh(cov)  # ascending eigenvalues, float64
    v3 = vecs[:, :, 0]
    towards = viewpoint[None, :] - keypoints
    sign = torch.where((v3 * towards).sum(-1) < 0, -1.0, 1.0).to(v3.dtype)
    return v3 * sign[:, None]


def extract_patches(
    points: np.ndarray,
    keypoints: np.ndarray,
    radius: float,
    cfg: PatchConfig,
    rng: np.random.Generator,
    gravity_aligned: bool = False,
    viewpoint: Optional[np.ndarray] = None,
    index: Optional[RadiusIndex] = None,
) -> Patches:
    """Ball-query, align and normalize one patch per keypoint.

    ``viewpoint`` is the sensor position in the cloud's frame (the origin for scans in the sensor
    frame, as real scans are); it disambiguates the sign of each patch's PCA axis. ``index``: a
    :class:`~bufferx_o3d.sampling.RadiusIndex` of ``points`` to reuse (built here otherwise).
    """
    index = index if index is not None else RadiusIndex(points, radius)
    idx, counts, distinct = index.ball_query(keypoints, radius, cfg.num_patch_points, rng)
    # Offsets from the keypoint taken in float64, then kept in float32 (a difference of float64 values turns float32
    # the same way for a cloud and its shifted copy, so a UTM-offset pair stays the origin pair); the 3x3
    # covariances and the rotations in float64.
    kp = torch.from_numpy(keypoints)
    # (B, N_patch, 3) neighbours: numpy's row gather is a few times faster than torch's index_select here.
    neighbours = np.take(np.asarray(points, dtype=np.float64), idx, axis=0)
    offsets = torch.from_numpy(np.subtract(neighbours, keypoints[:, None, :], out=neighbours).astype(np.float32))
    if gravity_aligned:
        rot = torch.eye(3, dtype=torch.float64).repeat(len(kp), 1, 1)
    else:
        vp = (
            torch.zeros(3, dtype=torch.float64) if viewpoint is None else torch.from_numpy(np.asarray(viewpoint, float))
        )
        rot = rotation_to_z(local_reference_axes(offsets, kp, vp))
    local = offsets @ (rot.transpose(1, 2) / radius).float()
    return Patches(points=local, rotations=rot, keypoints=keypoints, counts=counts, distinct=distinct, radius=radius)


def spherical_voxelize(patch_points: torch.Tensor, cfg: PatchConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Bin normalized patch points into the (radial, H, W) spherical grid.

    Returns ``(cell_index (B, N) in [0, R*H*W), local (B, N, 3))`` where ``local`` is each point's
    offset from its cell centre, turned by minus the cell's azimuth and scaled to about [-1, 1].
    Cells are numbered ``(h * W + w) * R + r``: elevation, azimuth, then the radial shell fastest, so that a grid
    of per-cell features laid out (B, H, W, R, C) is already a channels-last image with (R, C) channels.
    """
    R, H, W = cfg.radial, cfg.height, cfg.sectors
    x, y, z = patch_points.permute(2, 0, 1).contiguous().unbind(0)  # contiguous (B, N) planes: faster elementwise
    rho = torch.sqrt(x * x + y * y + z * z).clamp(max=1.0 - 1e-6)
    elev = torch.acos((z / rho.clamp_min(1e-9)).clamp_(-1.0, 1.0))  # 0 at +z, pi at -z
    # Bin indices in int32 (half the memory traffic of int64); the cell index widens once, for the max-pool's scatter.
    ri = (rho * R).int().clamp_(0, R - 1)
    hi = (elev / np.pi * H).int().clamp_(0, H - 1)
    # Sector k covers azimuths [2 pi k / W - pi / W, 2 pi k / W + pi / W): centred on the cell centre. (This exact
    # sequence of float operations decides the sector of points on a border, which scans on angular grids have.)
    azimuth = torch.atan2(y, x).remainder_(2 * np.pi).div_(2 * np.pi).mul_(W).add_(0.5)
    wi = azimuth.floor_().int().remainder_(W)
    shell = ri * H + hi  # (radial, elevation) ring of the cell
    cell = ((hi * W + wi) * R + ri).long()
    # Rotate each point by minus its cell's azimuth, subtract the (now azimuth-0) cell centre, scale by R; the
    # cell centres and sector angles come from small tables indexed per point.
    cx, cz, cos_a, sin_a = _cell_tables(R, H, W, patch_points.device, patch_points.dtype)
    ca, sa = _lookup(cos_a, wi), _lookup(sin_a, wi)
    local = torch.stack((ca * x + sa * y - _lookup(cx, shell), ca * y - sa * x, z * R - _lookup(cz, shell)), dim=-1)
    return cell, local


def _lookup(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``table[index]`` for a 1-D table, through index_select (a few times faster than advanced indexing)."""
    return table.index_select(0, index.reshape(-1)).view(index.shape)


@functools.lru_cache(maxsize=16)
def _cell_tables(R: int, H: int, W: int, device: torch.device, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
    """Per (radial, elevation) ring the cell centre's x and z, per sector cos and sin of its azimuth, all times R."""
    k = torch.arange(R * H, device=device, dtype=torch.float64)
    rc, ec = (torch.div(k, H, rounding_mode="floor") + 0.5) / R, (k % H + 0.5) * (np.pi / H)
    angle = torch.arange(W, device=device, dtype=torch.float64) * (2 * np.pi / W)
    return tuple(
        (t * R).to(dtype) for t in (rc * torch.sin(ec), rc * torch.cos(ec), torch.cos(angle), torch.sin(angle))
    )
