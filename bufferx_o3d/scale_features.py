"""What the patch embedder and the networks make of one cloud at one scale (Sec. 4.2): its keypoints, their
descriptors and cylindrical maps, and each patch's local reference frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class ScaleFeatures:
    """Keypoints, descriptors and cylindrical maps of one cloud at one scale."""

    scale: str
    radius: float
    keypoints: np.ndarray  # (K, 3), in the caller's frame
    descriptors: torch.Tensor  # (K, D)
    maps: torch.Tensor  # (K, D, H, W), bfloat16 when the networks run in bf16
    rotations: torch.Tensor  # (K, 3, 3)
