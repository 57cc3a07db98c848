"""A relative depth prior made usable: per-frame scale and shift onto the tracked inverse depth.

Depth Anything V2's relative head predicts inverse depth up to an unknown positive scale and shift per image
(it is trained with an affine-invariant loss), so ``1 / depth ~ scale * relative + shift``. The tracker fits the
two numbers of each keyframe against its own current inverse depth on static, observed grid pixels, inside its
bundle-adjustment loop (``ggd_flow.tracking.tracker``), and mapping reuses the tracker's final fit. The fit is a
weighted least-squares line refined by iteratively reweighted least squares with Huber weights, the residuals'
scale taken from their median absolute value: network errors (reflections, thin structures, the sky) and
what the static mask missed are outliers that would tilt a plain least-squares fit, while a Huber fit keeps the
efficiency of least squares on the well-predicted bulk of the image. See docs/depth.md, "Alignment".
"""

from __future__ import annotations

import numpy as np
import torch

HUBER_K = 1.345
"""Huber threshold in robust standard deviations (95 % efficiency on Gaussian residuals)."""
MAD_TO_SIGMA = 1.4826
"""Median absolute residual -> standard deviation for Gaussian residuals."""
MIN_PIXELS = 16
"""Fewer used pixels than this and a frame's fit is not trusted."""


def _weighted_line(
    relative: torch.Tensor,  # [K, P]
    target: torch.Tensor,  # [K, P]
    weight: torch.Tensor,  # [K, P] >= 0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # scale [K], shift [K], solvable [K] bool
    """Closed-form weighted least squares of ``target ~ scale * relative + shift`` per row."""
    total = weight.sum(1)
    mean_x = (weight * relative).sum(1) / total.clamp_min(1e-300)
    mean_y = (weight * target).sum(1) / total.clamp_min(1e-300)
    dx = relative - mean_x[:, None]
    spread = (weight * dx * dx).sum(1)
    scale = (weight * dx * (target - mean_y[:, None])).sum(1) / spread.clamp_min(1e-300)
    # Centred sums: the normal equations stay well conditioned whatever the offset of the relative values.
    solvable = (total > 0) & (spread > 1e-12 * total * (mean_x * mean_x + 1e-12))
    return scale, mean_y - scale * mean_x, solvable


def fit_scale_shift(
    relative: torch.Tensor,  # [K, P] relative inverse depth of K frames
    target: torch.Tensor,  # [K, P] inverse depth to align to (the tracked one)
    weight: torch.Tensor,  # [K, P] >= 0, 0 = not used (dynamic, unobserved, unknown)
    iterations: int = 10,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # scale [K], shift [K], ok [K] bool
    """Robust per-row fit of ``target ~ scale * relative + shift`` (Huber IRLS, see the module docstring).

    ``ok`` is False where the fit cannot be trusted: fewer than :data:`MIN_PIXELS` used pixels, relative values
    without spread, or a scale that is not positive (inverse depth grows with the relative value).
    """
    assert relative.shape == target.shape == weight.shape and relative.ndim == 2, (
        f"relative {tuple(relative.shape)}, target {tuple(target.shape)}, weight {tuple(weight.shape)}: expected [K, P] each"
    )
    used = weight > 0
    robust = weight
    for _ in range(iterations):
        scale, shift, _ = _weighted_line(relative, target, robust)
        residual = (target - scale[:, None] * relative - shift[:, None]).abs()
        sigma = MAD_TO_SIGMA * torch.nanmedian(torch.where(used, residual, torch.nan), dim=1).values
        threshold = (HUBER_K * sigma).clamp_min(1e-12)[:, None]
        robust = weight * (threshold / residual.clamp_min(1e-300)).clamp(max=1.0)
    scale, shift, solvable = _weighted_line(relative, target, robust)
    ok = solvable & (used.sum(1) >= MIN_PIXELS) & (scale > 0) & torch.isfinite(scale) & torch.isfinite(shift)
    return scale, shift, ok


def aligned_depth(
    relative: np.ndarray,  # [H, W] relative inverse depth, 0 unknown
    scale: float,
    shift: float,
) -> np.ndarray:  # [H, W] float32 depth in the aligned units, 0 unknown
    """``1 / (scale * relative + shift)`` where that inverse depth is positive; 0 elsewhere (unknown)."""
    assert relative.ndim == 2, f"relative depth must be [H, W], got {relative.shape}"
    inverse = scale * relative.astype(np.float64) + shift
    known = (relative > 0) & (inverse > 0)
    return np.where(known, 1.0 / np.where(known, inverse, 1.0), 0.0).astype(np.float32)
