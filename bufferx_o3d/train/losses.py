"""The two training stages' losses (paper Sec. 4.4).

Stage "Desc": a hardest-in-batch contrastive loss on the descriptors plus the equivariance loss,
a cross-entropy over the W circular shifts of the cylindrical maps. Stage "Pose": a Huber loss on
the circular difference between the 3DCCN's soft-argmax offset and the ground-truth offset d*.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F


def circular_difference(a: torch.Tensor, b: torch.Tensor, period: float) -> torch.Tensor:
    """``a - b`` wrapped into ``[-period/2, period/2)``."""
    return torch.remainder(a - b + period / 2, period) - period / 2


def correlation_logits(map_p: torch.Tensor, map_q: torch.Tensor) -> torch.Tensor:
    """(B, W) mean per-cell cosine between ``roll(map_p, s)`` and ``map_q`` for each shift s.

    Both maps are (B, D, H, W) and unit-norm per cell, so every entry lies in [-1, 1]; entry s is
    largest when the target map is the source map turned by +s sectors.
    """
    if map_p.shape != map_q.shape or map_p.dim() != 4:
        raise ValueError(f"maps must both be (B, D, H, W), got {tuple(map_p.shape)} and {tuple(map_q.shape)}")
    W = map_p.shape[-1]
    # Circular cross-correlation along azimuth via the FFT: sum_w p[w - s] q[w].
    fp = torch.fft.rfft(map_p.float(), dim=-1)
    fq = torch.fft.rfft(map_q.float(), dim=-1)
    corr = torch.fft.irfft(fp * fq.conj(), n=W, dim=-1)  # corr[s'] = sum_w p[w + s'] q[w]
    corr = corr.sum(dim=(1, 2)) / (map_p.shape[-2] * W)
    return torch.roll(torch.flip(corr, dims=[-1]), 1, dims=-1)  # index s <-> shift +s


def equivariance_loss(
    map_p: torch.Tensor, map_q: torch.Tensor, yaw: torch.Tensor, weight: torch.Tensor, temperature: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cross-entropy of the yaw class ``round(d*) mod W`` under ``correlation / temperature``.

    ``weight`` (B,) is 1 for pairs whose reference axes agree (their d* is meaningful), 0 otherwise.
    Returns ``(loss, predicted shift (B,))``.
    """
    if temperature <= 0:
        raise ValueError(f"temperature must be positive, got {temperature}")
    logits = correlation_logits(map_p, map_q) / temperature
    W = logits.shape[-1]
    target = torch.remainder(torch.round(yaw), W).long()
    ce = F.cross_entropy(logits, target, reduction="none")
    loss = (ce * weight).sum() / weight.sum().clamp_min(1.0)
    return loss, logits.argmax(dim=-1)


def contrastive_loss(
    desc_p: torch.Tensor,
    desc_q: torch.Tensor,
    keypoints: torch.Tensor,
    pair_id: torch.Tensor,
    safe_radius: torch.Tensor,
    pos_margin: float = 0.1,
    neg_margin: float = 1.4,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Hardest-in-batch contrastive loss on unit descriptors (row i of p matches row i of q).

    Positives are pulled below ``pos_margin``; for each anchor the closest non-matching descriptor
    of the other side is pushed beyond ``neg_margin``. Pairs from the same cloud pair whose source
    keypoints lie within ``safe_radius`` of each other are not used as negatives (they may well
    describe the same surface). Returns ``(loss, top-1 accuracy in the batch)``.
    """
    B = desc_p.shape[0]
    if B < 2:
        raise ValueError("the contrastive loss needs at least two pairs in a batch")
    dist = torch.cdist(desc_p.float(), desc_q.float())  # (B, B)
    pos = dist.diagonal()
    near = (pair_id[:, None] == pair_id[None, :]) & (
        torch.cdist(keypoints.float(), keypoints.float()) < safe_radius[:, None]
    )
    near |= torch.eye(B, dtype=torch.bool, device=dist.device)
    masked = dist.masked_fill(near, float("inf"))
    neg_row = masked.min(dim=1).values
    neg_col = masked.min(dim=0).values
    finite = torch.isfinite
    loss = F.relu(pos - pos_margin).mean() + 0.5 * (
        F.relu(neg_margin - neg_row[finite(neg_row)]).mean() + F.relu(neg_margin - neg_col[finite(neg_col)]).mean()
    )
    accuracy = (pos < neg_row).float().mean()
    return loss, accuracy


def offset_loss(
    offset: torch.Tensor, yaw: torch.Tensor, weight: torch.Tensor, sectors: int, delta: float = 1.0
) -> torch.Tensor:
    """Huber loss (``delta``) on the circular difference between predicted and true offsets (sectors)."""
    diff = circular_difference(offset.float(), yaw.float(), sectors)
    huber = F.huber_loss(diff, torch.zeros_like(diff), delta=delta, reduction="none")
    return (huber * weight).sum() / weight.sum().clamp_min(1.0)


def yaw_accuracy(offset: torch.Tensor, yaw: torch.Tensor, weight: torch.Tensor, sectors: int) -> torch.Tensor:
    """Share of weighted pairs whose predicted offset is within one sector of d* (circularly)."""
    hit = (circular_difference(offset.float(), yaw.float(), sectors).abs() < 1.0).float()
    return (hit * weight).sum() / weight.sum().clamp_min(1.0)
