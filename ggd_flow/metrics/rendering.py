"""Rendering quality on static regions: PSNR and SSIM of a render against its input frame, dynamic pixels left out.

* PSNR: ``-10 log10(MSE)`` over the static pixels and the three channels, images in [0, 1] (peak 1).
* SSIM: the distractor-adaptive SSIM map (:func:`ggd_flow.mapping.ssim.adaptive_ssim_map`: Gaussian window
  11, sigma 1.5, windows that count only static pixels; with no dynamic pixel it is scikit-image's
  ``structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False)``), averaged over
  the static pixels. A plain SSIM would let the mover, visible in the input but not in the render, lower
  the score of the static pixels next to it.

No file I/O; uint8 frames in, floats out.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ggd_flow.mapping.ssim import adaptive_ssim_map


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
    x = render.astype(np.float64) / 255.0
    y = frame.astype(np.float64) / 255.0
    mse = float(((x - y) ** 2)[static].mean())
    psnr = float("inf") if mse == 0 else -10.0 * math.log10(mse)

    def as_batch(image: np.ndarray) -> torch.Tensor:  # [1, 3, H, W]
        return torch.from_numpy(image).permute(2, 0, 1)[None]

    mask = torch.from_numpy(static)[None, None]
    ssim_map = adaptive_ssim_map(as_batch(x), as_batch(y), mask)[0, 0].numpy()
    return psnr, float(ssim_map[static].mean())
