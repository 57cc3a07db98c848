"""Loss terms of GGD-SLAM's mapping and uncertainty equations, one named function per equation.

Images are ``[B, C, H, W]`` and per-pixel maps ``[B, 1, H, W]`` (the layout of
:mod:`ggd_flow.mapping.ssim`). The paper writes L1 norms and sums; here every term is a **mean**
(a sum divided by the number of elements it runs over, said per function), so that the weights
λ do not change with the image size. Each function returns a 0-d tensor.

Which tensors carry gradients is the caller's choice: the mapping step usually detaches the
uncertainty ``U`` (it weights the residuals) and the uncertainty step detaches the renders.

The weights λ1, λ2, λ3 have no defaults here: the paper does not fix them in the equations and the
two combinations (:func:`uncertainty_loss`, :func:`mapping_loss`) use different ones; they come from
the catalog. ``λ_d = 0.5`` and ``T_max = 0.1`` are the paper's (catalog ``mapping.lambda_d``,
``mapping.t_max``).
"""

from __future__ import annotations

import torch
from torch import Tensor

LAMBDA_D = 0.5
"""λ_d: weight of the depth term in L_3DGS."""
T_MAX = 0.1
"""T_max of the uncertainty prior: on dynamic pixels 1/U is pulled to 0.1, i.e. U to 10."""
ISOTROPIC_WEIGHT = 10.0
"""WildGS-SLAM's weight of the isotropic regulariser (10·mean|s − mean(s)|); applied by the caller."""


def _check_map(name: str, tensor: Tensor, shape: tuple[int, ...]) -> None:
    assert isinstance(tensor, Tensor), f"{name} must be a torch.Tensor, got {type(tensor).__name__}"
    assert tuple(tensor.shape) == shape, f"{name} is [B, 1, H, W] = {shape}, got shape {tuple(tensor.shape)}"


def _check_uncertainty(uncertainty: Tensor) -> None:  # [B, 1, H, W]
    assert uncertainty.is_floating_point(), f"uncertainty must be floating, got {uncertainty.dtype}"
    if not bool(torch.all(uncertainty > 0)) or not bool(torch.isfinite(uncertainty).all()):
        raise ValueError("uncertainty U must be finite and > 0 everywhere (e.g. softplus output plus a floor)")


def _weights(mask: Tensor | None, like: Tensor) -> Tensor:  # [B, 1, H, W] float
    """``mask`` (bool or float weights in [0, 1]) as float weights; all ones when None."""
    if mask is None:
        return torch.ones_like(like)
    assert mask.dtype == torch.bool or mask.is_floating_point(), f"mask must be bool or floating, got {mask.dtype}"
    return mask.to(like.dtype)


def _weighted_mean(values: Tensor, weights: Tensor, count_scale: int = 1) -> Tensor:  # [] scalar
    """``Σ weights·values / (count_scale·Σ weights)``; 0 (with zero gradient) when ``Σ weights = 0``."""
    total = weights.sum()
    if not bool(total > 0):
        return (values * weights).sum() * 0.0
    return (values * weights).sum() / (count_scale * total)


def photometric_depth_loss(
    rgb_render: Tensor,  # [B, C, H, W] rendered colour I_r
    rgb: Tensor,  # [B, C, H, W] observed colour I
    depth_render: Tensor,  # [B, 1, H, W] rendered depth D_r (metres)
    depth_est: Tensor,  # [B, 1, H, W] depth prior / keyframe depth D_est; <= 0 or non-finite = unknown
    uncertainty: Tensor,  # [B, 1, H, W] U > 0
    mask: Tensor | None = None,  # [B, 1, H, W] bool or float weights: the pixels that count (None: all)
    lambda_d: float = LAMBDA_D,
) -> Tensor:  # [] scalar
    """L_3DGS = (1 − λ_d)·|(I_r − I) / U²|₁ + λ_d·|(D_r − D_est) / U²|₁,  λ_d = 0.5.

    Both norms are means. The colour term averages over the ``mask`` pixels and all C channels
    (``Σ_p m_p Σ_c |I_r − I| / U_p² / (C·Σ_p m_p)``). The depth term averages over the ``mask``
    pixels whose ``D_est`` is valid (finite and > 0): ``Σ_p m_p v_p |D_r − D_est| / U_p² / Σ_p m_p v_p``;
    unknown depths contribute nothing, not even a NaN gradient. A term with no pixel to average is 0.
    """
    assert isinstance(rgb_render, Tensor) and rgb_render.ndim == 4, f"rgb_render is [B, C, H, W], got {getattr(rgb_render, 'shape', None)}"
    assert isinstance(rgb, Tensor) and rgb.shape == rgb_render.shape, f"rgb must have the shape of rgb_render {tuple(rgb_render.shape)}, got {tuple(rgb.shape)}"
    batch, channels, height, width = rgb_render.shape
    map_shape = (batch, 1, height, width)
    _check_map("depth_render", depth_render, map_shape)
    _check_map("depth_est", depth_est, map_shape)
    _check_map("uncertainty", uncertainty, map_shape)
    if mask is not None:
        _check_map("mask", mask, map_shape)
    assert 0.0 <= lambda_d <= 1.0, f"lambda_d must be in [0, 1], got {lambda_d}"
    _check_uncertainty(uncertainty)

    inverse_var = 1.0 / (uncertainty * uncertainty)  # [B, 1, H, W]
    weights = _weights(mask, uncertainty)
    colour = _weighted_mean(((rgb_render - rgb).abs() * inverse_var).sum(dim=1, keepdim=True), weights, channels)

    valid = torch.isfinite(depth_est) & (depth_est > 0)
    safe_est = torch.where(valid, depth_est, torch.zeros_like(depth_est))  # finite; weight 0 where unknown
    depth = _weighted_mean((depth_render - safe_est).abs() * inverse_var, weights * valid.to(weights.dtype))
    return (1.0 - lambda_d) * colour + lambda_d * depth


def uncertainty_prior_loss(
    uncertainty: Tensor,  # [B, 1, H, W] U > 0
    dynamic: Tensor,  # [B, 1, H, W] bool or float in [0, 1]: M, the GMM motion mask (True = moving)
    t_max: float = T_MAX,
) -> Tensor:  # [] scalar
    """L_prior = Σ M·|1/U − T_max|,  T_max = 0.1.

    The GMM prior: on pixels the motion model marks as moving, 1/U is pulled to T_max (U to 10, high
    uncertainty); other pixels are left to the data terms. The sum is divided by the number of
    pixels B·H·W (a mean over all pixels, with the non-moving ones contributing 0), so the weight
    λ2 does not depend on resolution and the term still grows with the size of the moving region,
    as the paper's sum does.
    """
    assert isinstance(uncertainty, Tensor) and uncertainty.ndim == 4 and uncertainty.shape[1] == 1, (
        f"uncertainty is [B, 1, H, W], got {getattr(uncertainty, 'shape', None)}"
    )
    _check_map("dynamic", dynamic, tuple(uncertainty.shape))
    _check_uncertainty(uncertainty)
    weights = _weights(dynamic, uncertainty)
    return (weights * (1.0 / uncertainty - t_max).abs()).mean()


def uncertainty_log_loss(
    uncertainty: Tensor,  # [B, 1, H, W] U > 0
) -> Tensor:  # [] scalar
    """The log U term of L_uncer: mean over all pixels of log U (stops U growing without bound)."""
    assert isinstance(uncertainty, Tensor) and uncertainty.ndim == 4 and uncertainty.shape[1] == 1, (
        f"uncertainty is [B, 1, H, W], got {getattr(uncertainty, 'shape', None)}"
    )
    _check_uncertainty(uncertainty)
    return torch.log(uncertainty).mean()


def uncertainty_loss(
    l_3dgs: Tensor,  # [] L_3DGS, from photometric_depth_loss (renders detached)
    l_prior: Tensor,  # [] L_prior, from uncertainty_prior_loss
    uncertainty: Tensor,  # [B, 1, H, W] U > 0
    *,
    lambda1: float,
    lambda2: float,
    lambda3: float,
) -> Tensor:  # [] scalar
    """L_uncer = λ1·L_3DGS + λ2·L_prior + λ3·log U, with log U the mean over pixels (:func:`uncertainty_log_loss`).

    The loss the uncertainty MLP is trained on: the 1/U² weighting in L_3DGS lowers U where the
    render fits, log U keeps U from growing without bound, L_prior raises it on moving pixels.
    """
    assert l_3dgs.ndim == 0 and l_prior.ndim == 0, f"l_3dgs and l_prior are scalars, got {tuple(l_3dgs.shape)} and {tuple(l_prior.shape)}"
    return lambda1 * l_3dgs + lambda2 * l_prior + lambda3 * uncertainty_log_loss(uncertainty)


def isotropic_loss(
    scales: Tensor,  # [N, 3] Gaussian scales (standard deviations, metres; not their logs)
) -> Tensor:  # [] scalar
    """L_iso = mean_{i,k} |s_ik − mean_k(s_ik)|: each Gaussian's three scales pulled to their own mean.

    WildGS-SLAM uses 10·mean|s − mean(s)|; the weight (:data:`ISOTROPIC_WEIGHT`) is the caller's, not
    applied here. No Gaussian: 0.
    """
    assert isinstance(scales, Tensor) and scales.ndim == 2 and scales.shape[1] == 3, (
        f"scales is [N, 3], got {getattr(scales, 'shape', None)}"
    )
    assert scales.is_floating_point(), f"scales must be floating, got {scales.dtype}"
    if scales.shape[0] == 0:
        return scales.sum() * 0.0
    return (scales - scales.mean(dim=1, keepdim=True)).abs().mean()


def mapping_loss(
    l_3dgs: Tensor,  # [] L_3DGS (uncertainty detached)
    l_iso: Tensor,  # [] L_iso
    l_ssim_dy: Tensor,  # [] L_ssim_dy, from ggd_flow.mapping.ssim.adaptive_ssim_loss
    *,
    lambda1: float,
    lambda2: float,
    lambda3: float,
) -> Tensor:  # [] scalar
    """L_map = λ1·L_3DGS + λ2·L_iso + λ3·L_ssim_dy: the loss the Gaussians are optimised on."""
    for name, term in (("l_3dgs", l_3dgs), ("l_iso", l_iso), ("l_ssim_dy", l_ssim_dy)):
        assert term.ndim == 0, f"{name} is a scalar, got shape {tuple(term.shape)}"
    return lambda1 * l_3dgs + lambda2 * l_iso + lambda3 * l_ssim_dy
