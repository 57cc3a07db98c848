"""Distractor-adaptive SSIM (GGD-SLAM's L_ssim_dy): SSIM whose windows see static pixels only.

Plain SSIM slides a Gaussian window ``w`` over both images and compares local means, variances and
the covariance. Near a moving object those local statistics mix the object into the static
background, so the map would be pulled towards the distractor. The adaptive version multiplies the
window by the static mask, ``w_ad = w ⊙ S``, and renormalises by ``N_ad = Σ w ⊙ S``, so every window
sum (means, variances, covariance) is a weighted average over the window's static pixels only.

Exact by construction:

- A pixel with ``S = 0`` has zero weight in every window sum; its value is replaced by 0 before the
  sums (``torch.where``), so changing it (even to NaN or inf) changes no value of the map at any
  pixel and no gradient, and its own gradient is exactly 0.
- :func:`adaptive_ssim_loss` averages the map over static pixels only.

Borders: the convolution pads with zeros, and the padding counts as ``S = 0`` (it is outside the
image), so ``N_ad`` is the weight that actually lies inside the image and on static pixels; the
statistics at the border are correct weighted averages over the truncated window, not averages
diluted by the padding. With ``S ≡ 1`` the map equals scikit-image's
``structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
data_range=1)`` wherever the window lies inside the image (scikit-image reflects at the border;
that is the only difference), which ``tests/test_mapping_ssim.py`` checks.

A window with no static pixel at all (``N_ad = 0``; its centre pixel is then dynamic itself) gets
means, variances and covariance 0, hence SSIM ``(C1·C2)/(C1·C2) = 1`` exactly, with zero gradient and
no NaN. Such pixels never enter the loss anyway (they are dynamic).

Constants: images are float in [0, 1], so the data range is ``L = 1`` and
``C1 = (0.01·L)² = 1e-4``, ``C2 = (0.03·L)² = 9e-4`` (Wang et al. 2004, and scikit-image's defaults
for ``data_range=1``). Scale images to [0, 1] before calling.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

DATA_RANGE = 1.0
"""L: images are float in [0, 1]."""
K1 = 0.01
K2 = 0.03
C1 = (K1 * DATA_RANGE) ** 2
"""Stabiliser of the luminance term, (0.01·L)²."""
C2 = (K2 * DATA_RANGE) ** 2
"""Stabiliser of the contrast-structure term, (0.03·L)²."""


def _check_inputs(
    x: Tensor,  # [B, C, H, W]
    y: Tensor,  # [B, C, H, W]
    static: Tensor,  # [B, 1, H, W]
    window: int,
    sigma: float,
) -> None:
    assert isinstance(x, Tensor) and isinstance(y, Tensor) and isinstance(static, Tensor), "x, y and static must be torch tensors"
    assert x.ndim == 4, f"x is [B, C, H, W], got shape {tuple(x.shape)}"
    assert y.shape == x.shape, f"y must have the shape of x {tuple(x.shape)}, got {tuple(y.shape)}"
    batch, _, height, width = x.shape
    assert tuple(static.shape) == (batch, 1, height, width), (
        f"static is [B, 1, H, W] = {(batch, 1, height, width)}, got shape {tuple(static.shape)}"
    )
    assert x.is_floating_point() and y.dtype == x.dtype, f"x and y must be floating tensors of one dtype, got {x.dtype} and {y.dtype}"
    assert static.dtype == torch.bool or static.is_floating_point(), f"static must be bool or floating, got {static.dtype}"
    assert isinstance(window, int) and window >= 1 and window % 2 == 1, f"window must be an odd positive int, got {window!r}"
    assert sigma > 0, f"sigma must be positive, got {sigma}"


def gaussian_window(window: int, sigma: float, dtype: torch.dtype, device: torch.device | str = "cpu") -> Tensor:  # [window]
    """1-D Gaussian ``g(t) ∝ exp(-t² / (2σ²))`` for ``t = -r .. r``, ``r = (window - 1) / 2``, summing to 1.

    The 2-D window is ``w(u, v) = g(u)·g(v)``. ``window = 11, sigma = 1.5`` is scipy's
    ``gaussian_filter(sigma=1.5, truncate=3.5)`` kernel, the one scikit-image uses.
    """
    offsets = torch.arange(window, dtype=torch.float64, device=device) - (window - 1) / 2
    kernel = torch.exp(-(offsets**2) / (2.0 * sigma**2))
    return (kernel / kernel.sum()).to(dtype)


def window_sums(
    maps: Tensor,  # [B, K, H, W]
    kernel: Tensor,  # [k], k odd
) -> Tensor:  # [B, K, H, W]
    """``Σ_q w(q)·maps(p + q)`` for every channel: separable Gaussian, zero padding (same size out)."""
    channels = maps.shape[1]
    size = kernel.shape[0]
    radius = (size - 1) // 2
    horizontal = kernel.reshape(1, 1, 1, size).expand(channels, 1, 1, size)
    vertical = kernel.reshape(1, 1, size, 1).expand(channels, 1, size, 1)
    out = F.conv2d(maps, horizontal, padding=(0, radius), groups=channels)
    return F.conv2d(out, vertical, padding=(radius, 0), groups=channels)


def adaptive_moments(
    x: Tensor,  # [B, C, H, W]
    y: Tensor,  # [B, C, H, W]
    static: Tensor,  # [B, 1, H, W] float in [0, 1]
    kernel: Tensor,  # [k]
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:  # 5 x [B, C, H, W]
    """Local statistics under the distractor-adaptive window ``w_ad = w ⊙ S``::

        N_ad(p)    = Σ_q w(q) S(p+q)
        μ_x(p)     = Σ_q w(q) S(p+q) x(p+q) / N_ad(p)                  (μ_y alike)
        σ_x²(p)    = Σ_q w(q) S(p+q) x(p+q)² / N_ad(p) − μ_x(p)²        (σ_y² alike)
        σ_xy(p)    = Σ_q w(q) S(p+q) x(p+q) y(p+q) / N_ad(p) − μ_x(p) μ_y(p)

    (population moments, scikit-image's ``use_sample_covariance=False``). Pixels outside the image
    count as ``S = 0``. Where ``N_ad = 0`` (no static pixel in the window) all five are 0.
    Returns ``(μ_x, μ_y, σ_x², σ_y², σ_xy)``.
    """
    channels = x.shape[1]
    keep = static > 0  # [B, 1, H, W]
    # Zero the dynamic pixels' values: S·x would already be 0 for finite x, where() also for NaN/inf.
    xs = torch.where(keep, x, torch.zeros((), dtype=x.dtype, device=x.device)) * static
    ys = torch.where(keep, y, torch.zeros((), dtype=y.dtype, device=y.device)) * static
    xm = torch.where(keep, x, torch.zeros((), dtype=x.dtype, device=x.device))
    ym = torch.where(keep, y, torch.zeros((), dtype=y.dtype, device=y.device))
    stack = torch.cat([static, xs, ys, xs * xm, ys * ym, xs * ym], dim=1)  # [B, 1 + 5C, H, W]
    sums = window_sums(stack, kernel)
    norm = sums[:, :1]  # [B, 1, H, W] N_ad
    # N_ad > 0 exactly when some static pixel lies in the window: decided by a max-pool of the mask,
    # which is exact, rather than by comparing a floating convolution with 0. Separable (rows, then
    # columns): the same maximum as the square pool at a fraction of its cost.
    size = kernel.shape[0]
    radius = (size - 1) // 2
    rows = F.max_pool2d(keep.to(x.dtype), kernel_size=(1, size), stride=1, padding=(0, radius))
    valid = F.max_pool2d(rows, kernel_size=(size, 1), stride=1, padding=(radius, 0)) > 0
    safe_norm = torch.where(valid, norm, torch.ones((), dtype=x.dtype, device=x.device))
    zero = torch.zeros((), dtype=x.dtype, device=x.device)
    means = torch.where(valid, sums[:, 1:] / safe_norm, zero)  # [B, 5C, H, W] E_ad[.]
    mu_x, mu_y = means[:, :channels], means[:, channels:2 * channels]
    e_xx, e_yy, e_xy = means[:, 2 * channels:3 * channels], means[:, 3 * channels:4 * channels], means[:, 4 * channels:]
    return mu_x, mu_y, e_xx - mu_x * mu_x, e_yy - mu_y * mu_y, e_xy - mu_x * mu_y


def ssim_from_moments(
    mu_x: Tensor,  # [B, C, H, W]
    mu_y: Tensor,  # [B, C, H, W]
    var_x: Tensor,  # [B, C, H, W]
    var_y: Tensor,  # [B, C, H, W]
    cov_xy: Tensor,  # [B, C, H, W]
) -> Tensor:  # [B, C, H, W]
    """SSIM (Wang et al. 2004) from local statistics::

        SSIM = (2 μ_x μ_y + C1)(2 σ_xy + C2) / ((μ_x² + μ_y² + C1)(σ_x² + σ_y² + C2)),

    ``C1 = (0.01·L)²``, ``C2 = (0.03·L)²``, ``L = 1``.
    """
    numerator = (2 * mu_x * mu_y + C1) * (2 * cov_xy + C2)
    denominator = (mu_x * mu_x + mu_y * mu_y + C1) * (var_x + var_y + C2)
    return numerator / denominator


def adaptive_ssim_map(
    x: Tensor,  # [B, C, H, W] float in [0, 1]
    y: Tensor,  # [B, C, H, W] float in [0, 1]
    static: Tensor,  # [B, 1, H, W] bool, or float weights in [0, 1]; True/1 = static
    window: int = 11,
    sigma: float = 1.5,
) -> Tensor:  # [B, 1, H, W]
    """Distractor-adaptive SSIM map, averaged over channels::

        SSIM_ad(p) = (1/C) Σ_c SSIM(μ, σ² and σ_xy of channel c under w_ad = w ⊙ S, normalised by N_ad)

    (see :func:`adaptive_moments` and :func:`ssim_from_moments`). ``window`` is the side of the
    Gaussian window (odd), ``sigma`` its standard deviation in pixels. Values at every pixel are
    independent of the image values at dynamic pixels; a pixel whose whole window is dynamic gets 1.
    """
    _check_inputs(x, y, static, window, sigma)
    weights = static.to(x.dtype)
    kernel = gaussian_window(window, sigma, x.dtype, x.device)
    ssim = ssim_from_moments(*adaptive_moments(x, y, weights, kernel))
    return ssim.mean(dim=1, keepdim=True)


def adaptive_ssim_loss(
    x: Tensor,  # [B, C, H, W] float in [0, 1]
    y: Tensor,  # [B, C, H, W] float in [0, 1]
    static: Tensor,  # [B, 1, H, W] bool, or float weights in [0, 1]
    window: int = 11,
    sigma: float = 1.5,
) -> Tensor:  # [] scalar
    """L_ssim_dy = 1 − Σ_p S(p)·SSIM_ad(p) / Σ_p S(p), over all pixels of the batch.

    With a boolean mask this is 1 − the mean of the map over the static pixels. Without any static
    pixel the loss is defined as 0 (nothing to compare), with zero gradient.
    """
    ssim = adaptive_ssim_map(x, y, static, window, sigma)  # [B, 1, H, W]
    weights = static.to(x.dtype)
    total = weights.sum()
    if not bool(total > 0):
        return ssim.sum() * 0.0
    return 1.0 - (ssim * weights).sum() / total
