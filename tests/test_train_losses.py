"""The training losses on hand-made inputs."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from bufferx_o3d.train.losses import (
    circular_difference,
    contrastive_loss,
    correlation_logits,
    equivariance_loss,
    offset_loss,
    yaw_accuracy,
)

W = 20


def _maps(b: int = 4, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return F.normalize(torch.randn(b, 8, 7, W, generator=g), dim=1)


def test_correlation_matches_explicit_rolls_and_peaks_at_the_shift():
    p = _maps()
    q = torch.roll(p, 7, dims=-1)
    logits = correlation_logits(p, q)
    explicit = torch.stack([(torch.roll(p, s, dims=-1) * q).sum(dim=(1, 2, 3)) / (7 * W) for s in range(W)], dim=1)
    assert torch.allclose(logits, explicit, atol=1e-5)
    assert (logits.argmax(dim=1) == 7).all()
    assert torch.allclose(logits[:, 7], torch.ones(4), atol=1e-5)


def test_equivariance_loss_is_minimal_at_the_true_shift():
    p = _maps()
    q = torch.roll(p, 3, dims=-1)
    w = torch.ones(4)
    losses = [equivariance_loss(p, q, torch.full((4,), float(s)), w)[0].item() for s in range(W)]
    assert min(range(W), key=losses.__getitem__) == 3
    # d* = 3.4 rounds to class 3, and 22.6 wraps to class 3 too.
    assert abs(equivariance_loss(p, q, torch.full((4,), 3.4), w)[0].item() - losses[3]) < 1e-6
    assert abs(equivariance_loss(p, q, torch.full((4,), 22.6), w)[0].item() - losses[3]) < 1e-6
    _, pred = equivariance_loss(p, q, torch.zeros(4), w)
    assert (pred == 3).all()


def test_equivariance_loss_ignores_zero_weight_pairs():
    p = _maps()
    q = torch.roll(p, 3, dims=-1)
    yaw = torch.tensor([3.0, 3.0, 10.0, 10.0])  # the last two are wrong but carry no weight
    good, _ = equivariance_loss(p, q, yaw, torch.tensor([1.0, 1.0, 0.0, 0.0]))
    bad, _ = equivariance_loss(p, q, yaw, torch.ones(4))
    assert good < bad


def test_huber_on_circular_difference_wraps():
    assert torch.allclose(circular_difference(torch.tensor([19.5]), torch.tensor([0.2]), W), torch.tensor([-0.7]))
    w = torch.ones(1)
    near_wrap = offset_loss(torch.tensor([19.5]), torch.tensor([0.2]), w, W)
    assert torch.allclose(near_wrap, torch.tensor(0.5 * 0.7**2), atol=1e-6)  # quadratic part, delta = 1
    far = offset_loss(torch.tensor([10.0]), torch.tensor([0.0]), w, W)
    assert torch.allclose(far, torch.tensor(10.0 - 0.5), atol=1e-6)  # linear part: |d| - delta / 2
    assert yaw_accuracy(torch.tensor([19.5, 5.0]), torch.tensor([0.2, 7.0]), torch.ones(2), W).item() == 0.5


def test_contrastive_loss_rewards_matching_descriptors_and_masks_near_negatives():
    g = torch.Generator().manual_seed(1)
    d = F.normalize(torch.randn(16, 32, generator=g), dim=1)
    kp = torch.arange(16, dtype=torch.float32)[:, None].repeat(1, 3)  # keypoints 1.7 m apart
    pid = torch.zeros(16, dtype=torch.long)
    radius = torch.full((16,), 0.3)
    same, acc_same = contrastive_loss(d, d, kp, pid, radius)
    shuffled, acc_shuf = contrastive_loss(d, d[torch.roll(torch.arange(16), 1)], kp, pid, radius)
    assert acc_same.item() == 1.0 and acc_shuf.item() < 0.5
    assert same < shuffled
    # Two copies of one keypoint: a duplicate is not a negative when it lies within the safe radius.
    dup = d.clone()
    dup[1] = dup[0]
    kp_near = kp.clone()
    kp_near[1] = kp_near[0]
    masked, _ = contrastive_loss(dup, dup, kp_near, pid, radius)
    unmasked, _ = contrastive_loss(dup, dup, kp, pid, radius)
    assert masked < unmasked
