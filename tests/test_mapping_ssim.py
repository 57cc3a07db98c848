"""Distractor-adaptive SSIM: scikit-image agreement, exact independence of dynamic pixels, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from ggd_flow.mapping.ssim import C1, C2, adaptive_ssim_loss, adaptive_ssim_map, gaussian_window

RADIUS = 5  # window 11


def _images(seed: int, batch: int = 1, channels: int = 3, height: int = 24, width: int = 30, dtype=torch.float64):
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, channels, height, width, generator=gen, dtype=dtype)
    # y: x mixed with noise, more of it to the right, so the SSIM values spread over (0, 1).
    mix = torch.linspace(0.0, 0.8, width, dtype=dtype)
    y = (1 - mix) * x + mix * torch.rand(batch, channels, height, width, generator=gen, dtype=dtype)
    return x, y


def _dynamic_blob(batch: int, height: int, width: int) -> torch.Tensor:  # [B, 1, H, W] bool, True = dynamic
    rows = torch.arange(height)[:, None]
    cols = torch.arange(width)[None, :]
    blob = ((rows - height // 2) ** 2 + (cols - width // 3) ** 2) <= 16
    return blob.expand(batch, 1, height, width).clone()


def test_constants_are_data_range_one():
    assert C1 == pytest.approx(1e-4) and C2 == pytest.approx(9e-4)


def test_window_matches_scipy_gaussian_kernel():
    from scipy.ndimage import gaussian_filter1d

    ours = gaussian_window(11, 1.5, torch.float64).numpy()
    impulse = np.zeros(31)
    impulse[15] = 1.0
    theirs = gaussian_filter1d(impulse, sigma=1.5, truncate=3.5, mode="constant")[10:21]  # the kernel, radius 5
    assert np.count_nonzero(gaussian_filter1d(impulse, sigma=1.5, truncate=3.5, mode="constant")) == 11
    np.testing.assert_allclose(ours, theirs, atol=1e-15)


@pytest.mark.parametrize("channels", [1, 3])
def test_all_static_equals_skimage_in_interior(channels):
    x, y = _images(0, batch=2, channels=channels)
    static = torch.ones(2, 1, *x.shape[2:], dtype=torch.bool)
    ours = adaptive_ssim_map(x, y, static)
    assert ours.shape == (2, 1, *x.shape[2:])
    for b in range(2):
        a = x[b].permute(1, 2, 0).numpy()
        c = y[b].permute(1, 2, 0).numpy()
        _, full = structural_similarity(
            a, c, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=2, full=True
        )
        reference = full.mean(axis=2)
        inner = (slice(RADIUS, -RADIUS), slice(RADIUS, -RADIUS))
        np.testing.assert_allclose(ours[b, 0].numpy()[inner], reference[inner], atol=1e-5, rtol=0)
        # Not a tautology: the values are spread out.
        assert reference[inner].max() - reference[inner].min() > 0.3


def test_all_static_float32_close_to_float64():
    x, y = _images(1)
    static = torch.ones(1, 1, *x.shape[2:])
    full = adaptive_ssim_map(x, y, static)
    single = adaptive_ssim_map(x.float(), y.float(), static.float())
    assert single.dtype == torch.float32
    torch.testing.assert_close(single.double(), full, atol=2e-4, rtol=0)


def test_identical_images_give_one():
    x, _ = _images(2)
    static = ~_dynamic_blob(1, *x.shape[2:])
    ssim = adaptive_ssim_map(x, x.clone(), static)
    torch.testing.assert_close(ssim, torch.ones_like(ssim), atol=1e-9, rtol=0)
    assert adaptive_ssim_loss(x, x.clone(), static).abs() < 1e-9


def test_border_normalisation_constant_image():
    # Constant images: with the normalisation by N_ad the border means are the constant itself, so
    # the map is 1 everywhere even where the window hangs over the zero padding.
    x = torch.full((1, 3, 9, 10), 0.6, dtype=torch.float64)
    static = torch.ones(1, 1, 9, 10, dtype=torch.bool)
    torch.testing.assert_close(adaptive_ssim_map(x, x.clone(), static), torch.ones(1, 1, 9, 10, dtype=torch.float64))
    # A brightness change: SSIM = (2ab + C1) / (a^2 + b^2 + C1) at every pixel, borders included.
    y = torch.full_like(x, 0.4)
    expected = (2 * 0.6 * 0.4 + C1) / (0.6**2 + 0.4**2 + C1)
    torch.testing.assert_close(adaptive_ssim_map(x, y, static), torch.full((1, 1, 9, 10), expected, dtype=torch.float64))


def test_dynamic_pixels_change_nothing():
    x, y = _images(3, batch=2)
    dynamic = _dynamic_blob(2, *x.shape[2:])
    static = ~dynamic
    gen = torch.Generator().manual_seed(7)
    x2 = torch.where(dynamic, torch.rand(x.shape, generator=gen, dtype=x.dtype), x)
    y2 = torch.where(dynamic, torch.rand(y.shape, generator=gen, dtype=y.dtype), y)
    x3 = torch.where(dynamic, torch.full_like(x, float("nan")), x)  # even NaN under the mask is harmless

    results = []
    for xi, yi in ((x, y), (x2, y2), (x3, y2)):
        xi = xi.clone().requires_grad_(True)
        yi = yi.clone().requires_grad_(True)
        ssim = adaptive_ssim_map(xi, yi, static)
        loss = adaptive_ssim_loss(xi, yi, static)
        gx, gy = torch.autograd.grad(loss, (xi, yi))
        results.append((ssim.detach(), loss.detach(), gx, gy))

    base = results[0]
    assert base[1] > 0.05  # a real loss, not a degenerate case
    assert torch.count_nonzero(base[2][static.expand_as(base[2])]) > 0
    for other in results[1:]:
        assert torch.equal(other[0], base[0])  # the map, at every pixel
        assert torch.equal(other[1], base[1])  # the loss, bit for bit
        assert torch.equal(other[2], base[2]) and torch.equal(other[3], base[3])  # the gradients
    # Dynamic pixels receive exactly zero gradient.
    assert torch.all(base[2][dynamic.expand_as(base[2])] == 0)
    assert torch.all(base[3][dynamic.expand_as(base[3])] == 0)


def test_static_neighbourhood_is_what_counts():
    # Next to a dynamic blob, plain SSIM sees the blob; the adaptive one does not.
    x, y = _images(4)
    dynamic = _dynamic_blob(1, *x.shape[2:])
    y_blob = torch.where(dynamic, torch.zeros_like(y), y)
    adaptive = adaptive_ssim_map(x, y_blob, ~dynamic)
    plain = adaptive_ssim_map(x, y_blob, torch.ones_like(dynamic))
    reference = adaptive_ssim_map(x, y, ~dynamic)
    near = (~dynamic) & (torch.nn.functional.max_pool2d(dynamic.double(), 11, 1, 5) > 0)
    assert torch.equal(adaptive[near], reference[near])
    assert (plain[near] - reference[near]).abs().max() > 1e-2


def test_gradcheck_float64(one_torch_thread):
    gen = torch.Generator().manual_seed(5)
    x = torch.rand(1, 2, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    y = torch.rand(1, 2, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    static = torch.rand(1, 1, 5, 6, generator=gen) > 0.3
    static[0, 0, 0, 0] = False
    assert torch.autograd.gradcheck(lambda a, b: adaptive_ssim_map(a, b, static, window=5, sigma=1.0), (x, y))
    soft = torch.rand(1, 1, 5, 6, generator=gen, dtype=torch.float64) * static
    assert torch.autograd.gradcheck(lambda a, b: adaptive_ssim_loss(a, b, soft, window=5, sigma=1.0), (x, y))


def test_all_dynamic_windows_are_one_and_finite():
    x, y = _images(6, height=20, width=20)
    static = torch.zeros(1, 1, 20, 20, dtype=torch.bool)
    static[..., :3, :3] = True  # far corner static: most windows see no static pixel at all
    xr = x.clone().requires_grad_(True)
    ssim = adaptive_ssim_map(xr, y, static)
    assert torch.isfinite(ssim).all()
    assert torch.all(ssim[..., 12:, 12:] == 1.0)
    loss = adaptive_ssim_loss(xr, y, static)
    (grad,) = torch.autograd.grad(loss, xr)
    assert torch.isfinite(loss) and torch.isfinite(grad).all()

    # No static pixel anywhere: map 1, loss 0, gradient 0.
    none = torch.zeros(1, 1, 20, 20, dtype=torch.bool)
    xr = x.clone().requires_grad_(True)
    assert torch.all(adaptive_ssim_map(xr, y, none) == 1.0)
    loss = adaptive_ssim_loss(xr, y, none)
    (grad,) = torch.autograd.grad(loss, xr)
    assert loss.item() == 0.0 and torch.all(grad == 0)


def test_single_static_corner_pixel_window_is_finite_float32():
    # A window whose only static pixel sits at its far corner: N_ad ~ 1e-6, still finite in float32.
    x, y = _images(8, height=12, width=12, dtype=torch.float32)
    static = torch.zeros(1, 1, 12, 12, dtype=torch.bool)
    static[0, 0, 0, 0] = True
    xr = x.clone().requires_grad_(True)
    ssim = adaptive_ssim_map(xr, y, static)
    (grad,) = torch.autograd.grad(ssim.sum(), xr)
    assert torch.isfinite(ssim).all() and torch.isfinite(grad).all()


@pytest.mark.parametrize(
    "x_shape, y_shape, s_shape",
    [
        ((1, 3, 8, 8), (1, 3, 8, 9), (1, 1, 8, 8)),  # x and y differ
        ((1, 3, 8, 8), (1, 3, 8, 8), (1, 3, 8, 8)),  # mask with channels
        ((1, 3, 8, 8), (1, 3, 8, 8), (2, 1, 8, 8)),  # mask batch
        ((3, 8, 8), (3, 8, 8), (1, 8, 8)),  # no batch dimension
    ],
)
def test_wrong_shapes_refused(x_shape, y_shape, s_shape):
    with pytest.raises(AssertionError):
        adaptive_ssim_map(torch.rand(x_shape), torch.rand(y_shape), torch.ones(s_shape, dtype=torch.bool))


def test_bad_window_refused():
    x = torch.rand(1, 1, 8, 8)
    static = torch.ones(1, 1, 8, 8, dtype=torch.bool)
    for window in (0, 4, 2.0):
        with pytest.raises(AssertionError):
            adaptive_ssim_map(x, x, static, window=window)
    with pytest.raises(AssertionError):
        adaptive_ssim_map(x, x, static, sigma=0.0)
    with pytest.raises(AssertionError):
        adaptive_ssim_map(x.to(torch.uint8), x.to(torch.uint8), static)
