"""The uncertainty MLP of GGD-SLAM's mapping: patch features -> U per patch -> U per pixel.

A shallow per-patch MLP (two hidden layers) on the features stage's output; ``U = floor + softplus(.)``
keeps it positive with a bounded weight ``1 / U^2 <= 1 / floor^2``. The last layer starts at zero with a
bias that gives U = 1 everywhere, so the first mapping steps weight every pixel alike. Per-pixel U is the
bilinear upsampling of the patch values to the frame (the grid covers the whole frame, as the motion
model's probabilities do, :func:`ggd_flow.motion.gmm.upsample_logits`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class UncertaintyMLP(nn.Module):
    """U > 0 per patch from its feature vector."""

    def __init__(self, channels: int, hidden: int = 32, floor: float = 0.1):
        super().__init__()
        assert channels > 0 and hidden > 0 and 0 < floor < 1, f"channels, hidden > 0 and floor in (0, 1); got {channels}, {hidden}, {floor}"
        self.floor = floor
        self.layers = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        last = self.layers[-1]
        nn.init.zeros_(last.weight)
        # softplus(b) = 1 - floor  <=>  b = log(exp(1 - floor) - 1): U starts at 1.
        nn.init.constant_(last.bias, math.log(math.expm1(1.0 - floor)))

    def forward(
        self,
        features: Tensor,  # [B, H', W', C] patch features
    ) -> Tensor:  # [B, H', W'] U per patch
        assert features.ndim == 4, f"features are [B, H', W', C], got shape {tuple(features.shape)}"
        return self.floor + F.softplus(self.layers(features)[..., 0])


def patch_to_pixels(
    per_patch: Tensor,  # [B, H', W']
    size: tuple[int, int],  # (H, W) of the frames
) -> Tensor:  # [B, 1, H, W]
    """Bilinear upsampling of a patch-grid map to the frame size (``align_corners=False``)."""
    assert per_patch.ndim == 3, f"per_patch is [B, H', W'], got shape {tuple(per_patch.shape)}"
    return F.interpolate(per_patch[:, None], size=size, mode="bilinear", align_corners=False)
