"""Static-region PSNR and SSIM of a render (ggd_flow.metrics.rendering)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ggd_flow.mapping.ssim import adaptive_ssim_map
from ggd_flow.metrics.rendering import static_psnr_ssim


def _pair(seed: int = 0):
    rng = np.random.default_rng(seed)
    frame = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    render = np.clip(frame.astype(int) + rng.integers(-20, 21, frame.shape), 0, 255).astype(np.uint8)
    static = np.ones((48, 64), bool)
    static[10:30, 20:40] = False
    return render, frame, static


def test_ssim_in_float32_matches_float64():
    render, frame, static = _pair()
    _, ssim = static_psnr_ssim(render, frame, static)

    def as_batch(image):  # [1, 3, H, W] float64
        return torch.from_numpy(image.astype(np.float64) / 255.0).permute(2, 0, 1)[None]

    reference = adaptive_ssim_map(as_batch(render), as_batch(frame), torch.from_numpy(static)[None, None])[0, 0].numpy()
    assert ssim == pytest.approx(float(reference[static].mean()), abs=1e-6)


def test_psnr_counts_static_pixels_only():
    render, frame, static = _pair(1)
    render[~static] = 255 - frame[~static]  # whatever the mover's pixels hold does not count
    psnr, _ = static_psnr_ssim(render, frame, static)
    error = (render.astype(np.float64) - frame) / 255.0
    assert psnr == pytest.approx(-10 * math.log10(float((error[static] ** 2).mean())), abs=1e-9)


def test_no_static_pixel_gives_nan_and_equal_images_inf():
    render, frame, static = _pair(2)
    assert all(math.isnan(v) for v in static_psnr_ssim(render, frame, np.zeros_like(static)))
    psnr, ssim = static_psnr_ssim(frame, frame, static)
    assert psnr == math.inf and ssim == pytest.approx(1.0, abs=1e-6)


def test_wrong_shapes_are_refused():
    render, frame, static = _pair()
    with pytest.raises(AssertionError, match="static is"):
        static_psnr_ssim(render, frame, static[:-1])
    with pytest.raises(AssertionError, match="render and frame"):
        static_psnr_ssim(render[..., :2], frame, static)
