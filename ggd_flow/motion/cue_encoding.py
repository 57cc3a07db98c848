"""How the ego-motion cue (the flow stage's residual, in cue units of 1 % of the image diagonal) is
turned into network inputs: a signed log compression, and the cue relative to the frame's mean
magnitude, so that a fast camera's leftover residual does not look like a mover.

Both learned models use these two operations, with their own constants:

* the GMM (``GMM.transform_cue``), on the cue pooled to the patch grid ``[..., H', W', K]``:
  ``signed_log(c, cue_scale)`` and ``signed_log(c / (mean |c| + GMM_FRAME_FLOOR))`` (a vector, K channels),
  and with ``GMMConfig.cue_median_floor`` also ``signed_log(c / (median |c| + cue_median_floor))``;
* the pixel refiner (``ggd_flow.motion.refine.encode_residual``), on the dense residual
  ``[B, 2, H, W]``: ``signed_log(r)`` and ``|r| / (mean |r| + REFINER_FRAME_FLOOR)`` (the magnitude
  alone, 1 channel, not compressed).

Why two sets of constants and not one encoding: each model was trained on its own (the GMM first,
the refiner later on a different input), and both are frozen into the shipped checkpoint
(``ggd_flow/motion/weights``). Giving either the other's encoding changes what its weights see,
so it would need retraining and every measured number in docs/gmm.md would move.
"""

from __future__ import annotations

import torch

GMM_FRAME_FLOOR = 0.5
"""Cue units added to the frame's mean cue magnitude before the GMM divides by it (patch grid)."""
REFINER_FRAME_FLOOR = 0.05
"""Cue units added to the frame's mean residual magnitude before the refiner divides by it (pixels)."""


def signed_log(values: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """``sign(x) * log(1 + |x| / scale)``, elementwise (any shape)."""
    return torch.sign(values) * torch.log1p(values.abs() / scale)


def relative_to_frame(
    values: torch.Tensor,  # any shape broadcastable with magnitude
    magnitude: torch.Tensor,  # [..., 1 at the channel axis, ...] cue magnitude per position
    spatial_dims: tuple[int, ...],  # the axes of the frame's positions (H, W)
    floor: float,  # cue units; keeps a still frame (mean ~ 0) finite
) -> torch.Tensor:
    """``values / (mean of magnitude over the frame + floor)``: the cue relative to its frame."""
    return values / (magnitude.mean(dim=spatial_dims, keepdim=True) + floor)


def relative_to_median(
    values: torch.Tensor,  # [..., H', W', K]
    magnitude: torch.Tensor,  # [..., H', W', 1] cue magnitude per position
    floor: float,  # cue units; keeps a still frame (median ~ 0) finite
) -> torch.Tensor:  # [..., H', W', K]
    """``values / (median of magnitude over the frame's H' x W' positions + floor)``: the cue relative to
    what most of the frame does, unaffected by a mover covering up to half of it (the mean is not)."""
    flat = magnitude.flatten(-3, -2)  # [..., H' W', 1]
    return values / (flat.median(dim=-2, keepdim=True).values.unsqueeze(-2) + floor)
