"""Sec. 4.3 hierarchical inlier search: intra-scale matching, pairwise transforms, cross-scale consensus."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .networks import BufferXNet, soft_argmax_offset, yaw_rotation


@dataclass
class ScaleMatches:
    """Mutual matches of one scale with one rigid-transform hypothesis each."""

    scale: str
    source_points: np.ndarray  # (M, 3)
    target_points: np.ndarray  # (M, 3)
    rotations: np.ndarray  # (M, 3, 3)
    translations: np.ndarray  # (M, 3)
    similarity: np.ndarray  # (M,) descriptor cosine similarity


def mutual_matching(desc_p: torch.Tensor, desc_q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (i, j) such that q_j is p_i's nearest descriptor and p_i is q_j's (cosine on unit vectors)."""
    sim = desc_p.float() @ desc_q.float().T
    if sim.device.type == "cpu" and sim.numel():
        # numpy's argmax along contiguous rows is ~10x faster than torch's on CPU, and the column argmax is a row
        # argmax of the transposed copy; both return the first maximum, as torch does.
        s = sim.numpy()
        nn_pq = torch.from_numpy(s.argmax(axis=1))
        nn_qp = torch.from_numpy(np.ascontiguousarray(s.T).argmax(axis=1))
    else:
        nn_pq = sim.argmax(dim=1)
        nn_qp = sim.argmax(dim=0)
    i = torch.arange(len(desc_p), device=desc_p.device)
    keep = nn_qp[nn_pq] == i
    return i[keep], nn_pq[keep]


def pairwise_transforms(
    rot_p: torch.Tensor, rot_q: torch.Tensor, kp_p: np.ndarray, kp_q: np.ndarray, offsets: torch.Tensor, sectors: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per match: R = R_q^T R_yaw(d) R_p and t = q - R p (Sec. 4.3, Eq. 9)."""
    r_yaw = yaw_rotation(offsets.cpu(), sectors)
    R = rot_q.double().transpose(1, 2) @ r_yaw @ rot_p.double()
    R = R.numpy()
    t = kp_q - np.einsum("nij,nj->ni", R, kp_p)
    return R, t


def estimate_yaw_offsets(net: BufferXNet, map_p: torch.Tensor, map_q: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """The 3DCCN's soft-argmax yaw offset d (in sectors) for each matched map pair."""
    out = []
    for a, b in zip(torch.split(map_p, chunk), torch.split(map_q, chunk)):
        out.append(soft_argmax_offset(net.pose(a, b)))
    if not out:
        return torch.zeros(0)
    return torch.cat(out)


def consensus_maximization(
    matches: list[ScaleMatches], base: float, range_slope: float, chunk: int = 256
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. 10: the hypothesis (from any scale) that maps the most matches (of all scales) within threshold.

    The inlier threshold of a (hypothesis, match) is ``base + range_slope * |p_m - p_pivot|``: a
    hypothesis built from one patch pair carries a small rotation error whose effect on a moved
    point grows with its distance from the pivot patch (the slope is that error's tangent, a share
    of one sector), and ``base`` covers the inherent offset of independently sampled keypoints.
    Returns ``(source (N, 3), target (N, 3), inlier mask (N,))`` over all scales' matches.
    """
    src = np.concatenate([m.source_points for m in matches]) if matches else np.zeros((0, 3))
    tgt = np.concatenate([m.target_points for m in matches]) if matches else np.zeros((0, 3))
    if len(src) == 0:
        return src, tgt, np.zeros(0, dtype=bool)
    R = np.concatenate([m.rotations for m in matches])
    t = np.concatenate([m.translations for m in matches])
    # float32 is exact enough here: the clouds are centred (see the pipeline), thresholds are centimetres.
    src_t, tgt_t = torch.from_numpy(src).float(), torch.from_numpy(tgt).float()
    R_t, t_t = torch.from_numpy(R).float(), torch.from_numpy(t).float()
    best_count, best_mask = -1, None
    for start in range(0, len(src), chunk):
        Rc, tc = R_t[start : start + chunk], t_t[start : start + chunk]
        moved = torch.matmul(src_t[None], Rc.transpose(1, 2)) + tc[:, None, :]
        err2 = (moved - tgt_t[None]).square().sum(-1)
        thr = base + range_slope * torch.cdist(src_t[start : start + chunk], src_t)
        inl = err2 < thr.square()
        counts = inl.sum(dim=1)
        k = int(counts.argmax())
        if int(counts[k]) > best_count:
            best_count, best_mask = int(counts[k]), inl[k].numpy()
    return src, tgt, best_mask
