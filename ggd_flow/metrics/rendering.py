"""Rendering quality on static regions: PSNR and SSIM of a render against its input frame, dynamic pixels left out.

* PSNR: ``-10 log10(MSE)`` over the static pixels and the three channels, images in [0, 1] (peak 1).
* SSIM: the distractor-adaptive SSIM map (:func:`ggd_flow.mapping.ssim.adaptive_ssim_map`: Gaussian window
  11, sigma 1.5, windows that count only static pixels; with no dynamic pixel it is scikit-image's
  ``structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False)``), averaged over
  the static pixels. A plain SSIM would let the mover, visible in the input but not in the render, lower
  the score of the static pixels next to it.

No file I/O; uint8 frames in, floats out. :func:`masked_psnr` is the PSNR on tensors, which the mapper also
logs per optimisation step.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ggd_flow.mapping.ssim import adaptive_ssim_map


def masked_psnr(
    rendered: torch.Tensor,  # [H, W, 3] in [0, 1]
    reference: torch.Tensor,  # [H, W, 3] in [0, 1]
    mask: torch.Tensor,  # [H, W] bool: the pixels that count
) -> float:
    """PSNR in dB over the masked pixels (all channels), peak 1; NaN without pixels, inf for equal images."""
    count = int(mask.sum())
    if count == 0:
        return float("nan")
    mse = float(((rendered - reference) ** 2)[mask].mean())
    return float("inf") if mse == 0 else -10.0 * math.log10(mse)


def static_psnr_ssim(
    render: np.ndarray,  # [H, W, 3] uint8
    frame: np.ndarray,  # [H, W, 3] uint8
    static: np.ndarray,  # [H, W] bool: the pixels that count
) -> tuple[float, float]:
    """(PSNR dB, SSIM) on the static pixels; (NaN, NaN) when no pixel is static, PSNR inf for equal images."""
    assert render.shape == frame.shape and render.ndim == 3 and render.shape[2] == 3, (
        f"render and frame are [H, W, 3], got {render.shape} and {frame.shape}"
    )
    assert static.shape == render.shape[:2] and static.dtype == bool, f"static is [H, W] bool, got {static.dtype} {static.shape}"
    if not static.any():
        return float("nan"), float("nan")
    x = torch.from_numpy(render.astype(np.float64) / 255.0)
    y = torch.from_numpy(frame.astype(np.float64) / 255.0)
    mask = torch.from_numpy(static)
    psnr = masked_psnr(x, y, mask)

    def as_batch(image: torch.Tensor) -> torch.Tensor:  # [1, 3, H, W] float32
        return image.permute(2, 0, 1)[None].float()

    # float32: 4x faster than float64 here; the mean over the static pixels moves by under 1e-6 (tested).
    ssim_map = adaptive_ssim_map(as_batch(x), as_batch(y), mask[None, None])[0, 0].double().numpy()
    return psnr, float(ssim_map[static].mean())
