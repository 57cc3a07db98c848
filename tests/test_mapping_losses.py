"""Loss terms of the mapping equations: hand-computed values on tiny cases, gradients, shapes."""

from __future__ import annotations

import math

import pytest
import torch

from ggd_flow.mapping.losses import (
    LAMBDA_D,
    T_MAX,
    isotropic_loss,
    mapping_loss,
    photometric_depth_loss,
    uncertainty_log_loss,
    uncertainty_loss,
    uncertainty_prior_loss,
)

F64 = torch.float64


def _tiny():
    """B=1, C=2, H=1, W=2: two pixels, hand-checkable."""
    rgb_render = torch.tensor([[[[0.5, 0.2]], [[0.1, 0.9]]]], dtype=F64)  # [1, 2, 1, 2]
    rgb = torch.tensor([[[[0.3, 0.2]], [[0.4, 0.5]]]], dtype=F64)
    depth_render = torch.tensor([[[[2.0, 3.0]]]], dtype=F64)  # [1, 1, 1, 2]
    depth_est = torch.tensor([[[[1.5, 3.5]]]], dtype=F64)
    uncertainty = torch.tensor([[[[1.0, 2.0]]]], dtype=F64)
    return rgb_render, rgb, depth_render, depth_est, uncertainty


def test_paper_constants():
    assert LAMBDA_D == 0.5 and T_MAX == 0.1


def test_photometric_depth_hand_computed():
    rgb_render, rgb, depth_render, depth_est, uncertainty = _tiny()
    # colour: pixel 0 |0.2| + |0.3| over U^2 = 1 -> 0.5; pixel 1 (0 + 0.4) / 4 = 0.1; mean over 4 elements
    colour = (0.5 + 0.1) / 4
    # depth: pixel 0 0.5 / 1, pixel 1 0.5 / 4; mean over 2 pixels
    depth = (0.5 + 0.125) / 2
    loss = photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, uncertainty)
    assert loss.shape == ()
    assert loss.item() == pytest.approx(0.5 * colour + 0.5 * depth, abs=1e-12)
    loss = photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, uncertainty, lambda_d=0.25)
    assert loss.item() == pytest.approx(0.75 * colour + 0.25 * depth, abs=1e-12)


def test_photometric_depth_masks():
    rgb_render, rgb, depth_render, depth_est, uncertainty = _tiny()
    # Only pixel 1 counts: colour 0.4 / 4 / 2 channels, depth 0.5 / 4.
    mask = torch.tensor([[[[False, True]]]])
    loss = photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, uncertainty, mask)
    assert loss.item() == pytest.approx(0.5 * 0.05 + 0.5 * 0.125, abs=1e-12)
    # Unknown depth at pixel 0 (0, NaN or inf): the depth term averages over pixel 1 only, colour over both.
    for unknown in (0.0, float("nan"), float("inf"), -1.0):
        est = depth_est.clone()
        est[..., 0] = unknown
        render = depth_render.clone().requires_grad_(True)
        loss = photometric_depth_loss(rgb_render, rgb, render, est, uncertainty)
        assert loss.item() == pytest.approx(0.5 * 0.15 + 0.5 * 0.125, abs=1e-12)
        (grad,) = torch.autograd.grad(loss, render)
        assert torch.isfinite(grad).all() and grad[..., 0].item() == 0.0
    # No valid depth at all: only the colour term remains, finite.
    loss = photometric_depth_loss(rgb_render, rgb, depth_render, torch.zeros_like(depth_est), uncertainty)
    assert loss.item() == pytest.approx(0.5 * 0.15, abs=1e-12)
    # Empty mask: 0.
    empty = torch.zeros(1, 1, 1, 2, dtype=torch.bool)
    assert photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, uncertainty, empty).item() == 0.0


def test_photometric_depth_gradients():
    rgb_render, rgb, depth_render, depth_est, uncertainty = _tiny()
    inputs = [t.clone().requires_grad_(True) for t in (rgb_render, depth_render, uncertainty)]
    loss = photometric_depth_loss(inputs[0], rgb, inputs[1], depth_est, inputs[2])
    grads = torch.autograd.grad(loss, inputs)
    assert all(torch.isfinite(g).all() for g in grads)
    # d/dU of |r| / U^2 = -2 |r| / U^3: pixel 0 colour 0.5/4 elements, depth 0.5/2 pixels.
    expected_u0 = -2 * (0.5 * 0.5 / 4 + 0.5 * 0.5 / 2)
    assert grads[2][0, 0, 0, 0].item() == pytest.approx(expected_u0, abs=1e-12)
    # gradcheck away from the kinks of |.|
    assert torch.autograd.gradcheck(
        lambda a, b, c: photometric_depth_loss(a, rgb, b, depth_est, c), tuple(t.detach().requires_grad_(True) for t in inputs)
    )


def test_photometric_depth_refuses_bad_inputs():
    rgb_render, rgb, depth_render, depth_est, uncertainty = _tiny()
    with pytest.raises(AssertionError):
        photometric_depth_loss(rgb_render, rgb[:, :1], depth_render, depth_est, uncertainty)
    with pytest.raises(AssertionError):
        photometric_depth_loss(rgb_render, rgb, depth_render[0], depth_est, uncertainty)
    with pytest.raises(AssertionError):
        photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, uncertainty.expand(1, 2, 1, 2))
    with pytest.raises(AssertionError):
        photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, uncertainty, torch.ones(1, 1, 2, 1, dtype=torch.bool))
    with pytest.raises(ValueError, match="uncertainty"):
        photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, torch.zeros_like(uncertainty))


def test_uncertainty_prior_hand_computed():
    uncertainty = torch.tensor([[[[1.0, 2.0], [10.0, 0.5]]]], dtype=F64)  # [1, 1, 2, 2]
    dynamic = torch.tensor([[[[True, False], [True, True]]]])
    # |1 - 0.1| + 0 + |0.1 - 0.1| + |2 - 0.1|, over 4 pixels
    expected = (0.9 + 0.0 + 1.9) / 4
    assert uncertainty_prior_loss(uncertainty, dynamic).item() == pytest.approx(expected, abs=1e-12)
    assert uncertainty_prior_loss(uncertainty, dynamic, t_max=0.5).item() == pytest.approx((0.5 + 0.4 + 1.5) / 4, abs=1e-12)
    assert uncertainty_prior_loss(uncertainty, torch.zeros_like(dynamic)).item() == 0.0
    u = uncertainty.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(uncertainty_prior_loss(u, dynamic), u)
    # d/dU |1/U - T| = -sign(1/U - T) / U^2; static pixel 1 gets 0
    assert grad[0, 0, 0, 0].item() == pytest.approx(-1.0 / 4, abs=1e-12)
    assert grad[0, 0, 0, 1].item() == 0.0
    assert grad[0, 0, 1, 1].item() == pytest.approx(-4.0 / 4, abs=1e-12)
    with pytest.raises(AssertionError):
        uncertainty_prior_loss(uncertainty, dynamic[..., :1])
    with pytest.raises(ValueError):
        uncertainty_prior_loss(-uncertainty, dynamic)


def test_uncertainty_loss_hand_computed():
    uncertainty = torch.tensor([[[[1.0, math.e]]]], dtype=F64)
    assert uncertainty_log_loss(uncertainty).item() == pytest.approx(0.5, abs=1e-12)
    l_3dgs = torch.tensor(0.3, dtype=F64)
    l_prior = torch.tensor(0.2, dtype=F64)
    loss = uncertainty_loss(l_3dgs, l_prior, uncertainty, lambda1=1.0, lambda2=2.0, lambda3=0.1)
    assert loss.item() == pytest.approx(0.3 + 0.4 + 0.05, abs=1e-12)
    # Through the whole chain, gradients reach U and stay finite.
    rgb_render, rgb, depth_render, depth_est, u = _tiny()
    u = u.requires_grad_(True)
    dynamic = torch.tensor([[[[True, False]]]])
    loss = uncertainty_loss(
        photometric_depth_loss(rgb_render, rgb, depth_render, depth_est, u),
        uncertainty_prior_loss(u, dynamic),
        u,
        lambda1=1.0,
        lambda2=0.5,
        lambda3=0.1,
    )
    (grad,) = torch.autograd.grad(loss, u)
    assert torch.isfinite(grad).all() and torch.count_nonzero(grad) == 2
    with pytest.raises(AssertionError):
        uncertainty_loss(torch.zeros(2), l_prior, uncertainty, lambda1=1, lambda2=1, lambda3=1)
    with pytest.raises(TypeError):
        uncertainty_loss(l_3dgs, l_prior, uncertainty)  # the weights are required


def test_isotropic_hand_computed():
    scales = torch.tensor([[1.0, 2.0, 3.0], [0.5, 0.5, 0.5]], dtype=F64)
    # |1-2| + 0 + |3-2| + 0 + 0 + 0, over 6
    assert isotropic_loss(scales).item() == pytest.approx(2.0 / 6, abs=1e-12)
    s = scales.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(isotropic_loss(s), s)
    assert torch.isfinite(grad).all()
    torch.testing.assert_close(grad[0], torch.tensor([-1.0, 0.0, 1.0], dtype=F64) / 6)
    assert torch.autograd.gradcheck(isotropic_loss, (torch.tensor([[0.1, 0.4, 0.9], [0.2, 0.3, 0.7]], dtype=F64, requires_grad=True),))
    assert isotropic_loss(torch.zeros(0, 3)).item() == 0.0
    for bad in (torch.zeros(4, 2), torch.zeros(3)):
        with pytest.raises(AssertionError):
            isotropic_loss(bad)


def test_mapping_loss_combination():
    terms = [torch.tensor(v, dtype=F64) for v in (0.5, 0.2, 0.3)]
    assert mapping_loss(*terms, lambda1=1.0, lambda2=10.0, lambda3=0.2).item() == pytest.approx(0.5 + 2.0 + 0.06, abs=1e-12)
    with pytest.raises(AssertionError):
        mapping_loss(torch.zeros(1), *terms[1:], lambda1=1.0, lambda2=1.0, lambda3=1.0)
