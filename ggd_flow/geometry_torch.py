"""Batched torch twin of :mod:`ggd_flow.geometry`, for the tracking solver and mapping.

The conventions are the ones :mod:`ggd_flow.geometry` fixes (camera-to-world poses, OpenCV camera
frame, pixel centres at integer coordinates, tangent order ``(rho, phi)`` and ``(rho, phi, sigma)``);
read them there. Its numpy functions are the float64 references these are tested against.

Every function takes floating tensors on any device, batched over leading dimensions (which
broadcast where a function takes several tensors), and returns the input dtype (intrinsics are cast
to the dtype of the points or pixels). float32 and float64 are tested; ``sim3_log`` and
``umeyama_alignment`` call ``torch.linalg``, which needs one of them. Near zero angle and zero
log-scale the exp/log coefficients switch to Taylor series (thresholds shared with the references),
so values and gradients are finite there, at exactly zero included. ``so3_log`` and the logs built
on it are not differentiable at an angle of exactly pi, where the sign of the axis is arbitrary.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ggd_flow.geometry import SIM3_SERIES_TERMS, SMALL_ANGLE, SMALL_SIM3

DEPTH_GUARD = 1e-12
"""|z| below which :func:`project` divides by this instead, as :func:`ggd_flow.geometry.project` does."""


def _check(name: str, tensor: Tensor, trailing: tuple[int, ...], spec: str) -> None:
    """Assert that ``tensor`` is a floating tensor whose shape ends in ``trailing``."""
    assert isinstance(tensor, Tensor), f"{name} must be a torch.Tensor {spec}, got {type(tensor).__name__}"
    assert tensor.ndim >= len(trailing) and tuple(tensor.shape[tensor.ndim - len(trailing):]) == trailing, (
        f"{name} is {spec}, got shape {tuple(tensor.shape)}"
    )
    assert tensor.is_floating_point(), f"{name} must be a floating tensor, got dtype {tensor.dtype}"


def _broadcast(what: str, *shapes: torch.Size) -> torch.Size:
    """The broadcast of the leading ``shapes``; a ValueError naming them when they do not broadcast."""
    try:
        return torch.broadcast_shapes(*shapes)
    except RuntimeError as err:
        listed = [tuple(shape) for shape in shapes]
        raise ValueError(f"{what}: leading dimensions do not broadcast, got shapes {listed}") from err


def _eye3(like: Tensor) -> Tensor:  # [3, 3]
    return torch.eye(3, dtype=like.dtype, device=like.device)


def _homogeneous(
    linear: Tensor,  # [..., 3, 3]
    translation: Tensor,  # [..., 3]
) -> Tensor:  # [..., 4, 4]
    """``[[linear, translation], [0, 0, 0, 1]]``, built without in-place writes so autograd sees it all."""
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=linear.dtype, device=linear.device)
    top = torch.cat([linear, translation[..., None]], dim=-1)
    return torch.cat([top, bottom.expand(*top.shape[:-2], 1, 4)], dim=-2)


def skew(
    v: Tensor,  # [..., 3]
) -> Tensor:  # [..., 3, 3]
    """Cross-product matrices: ``skew(v) @ w == v x w``."""
    _check("v", v, (3,), "[..., 3]")
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    return torch.stack(
        [torch.stack([zero, -z, y], -1), torch.stack([z, zero, -x], -1), torch.stack([-y, x, zero], -1)], dim=-2
    )


def _so3_coefficients(
    angle_sq: Tensor,  # [...]
) -> tuple[Tensor, Tensor, Tensor]:  # 3 x [...]
    """``sin t / t``, ``(1 - cos t) / t^2``, ``(t - sin t) / t^3`` of ``angle_sq = t^2``.

    With ``K = skew(phi)``: ``exp(K) = I + A K + B K^2``, and the left Jacobian (the translation
    part of the SE(3) exponential) is ``V = I + B K + C K^2``.
    """
    small = angle_sq < SMALL_ANGLE**2
    safe_sq = torch.where(small, 1.0, angle_sq)  # keeps the unused closed forms (and their gradients) off 0/0
    angle = safe_sq.sqrt()
    a = torch.where(small, 1 - angle_sq / 6 + angle_sq**2 / 120, angle.sin() / angle)
    b = torch.where(small, 0.5 - angle_sq / 24 + angle_sq**2 / 720, (1 - angle.cos()) / safe_sq)
    c = torch.where(small, 1 / 6 - angle_sq / 120 + angle_sq**2 / 5040, (angle - angle.sin()) / (safe_sq * angle))
    return a, b, c


def _se3_inverse_jacobian_coefficient(
    angle_sq: Tensor,  # [...]
) -> Tensor:  # [...]
    """``D`` with ``V^-1 = I - K / 2 + D K^2``: ``(1 - (t / 2) cot(t / 2)) / t^2``."""
    small = angle_sq < SMALL_ANGLE**2
    safe_sq = torch.where(small, 1.0, angle_sq)
    half = safe_sq.sqrt() / 2
    series = 1 / 12 + angle_sq / 720 + angle_sq**2 / 30240
    return torch.where(small, series, (1 - half * half.cos() / half.sin()) / safe_sq)


def _sim3_coefficients(
    log_scale: Tensor,  # [...]
    angle_sq: Tensor,  # [...]
) -> tuple[Tensor, Tensor, Tensor]:  # 3 x [...]
    """``a, b, c`` of the Sim(3) translation Jacobian ``W = a I + b K + c K^2``.

    ``W = sum_n (sigma I + K)^n / (n + 1)!``; the closed forms are in
    :func:`ggd_flow.geometry._sim3_coefficients`, which this mirrors step by step.
    """
    small_scale = log_scale.abs() < SMALL_SIM3
    small = log_scale**2 + angle_sq < SMALL_SIM3**2
    # Series: (sigma I + K)^n = P I + Q K + R K^2, and K^3 = -t^2 K gives the recursion below.
    # Inputs outside their branch are zeroed so the unused series stays small and finite.
    sigma = torch.where(small_scale, log_scale, 0.0)
    t_sq = torch.where(small, angle_sq, 0.0)
    p, q, r = torch.ones_like(sigma), torch.zeros_like(sigma), torch.zeros_like(sigma)
    a_series, b_series, c_series = torch.zeros_like(sigma), torch.zeros_like(sigma), torch.zeros_like(sigma)
    factorial = 1.0
    for n in range(SIM3_SERIES_TERMS):
        factorial *= n + 1
        a_series, b_series, c_series = a_series + p / factorial, b_series + q / factorial, c_series + r / factorial
        p, q, r = sigma * p, sigma * q + p - t_sq * r, sigma * r + q
    safe_sigma = torch.where(small_scale, 1.0, log_scale)
    a = torch.where(small_scale, a_series, torch.expm1(safe_sigma) / safe_sigma)
    rot_a, rot_b, _ = _so3_coefficients(angle_sq)
    cos_angle = 1 - angle_sq * rot_b  # cos t without a square root, so gradients stay finite at t = 0
    safe_z_sq = torch.where(small, 1.0, log_scale**2 + angle_sq)
    scale = log_scale.exp()
    b = torch.where(small, b_series, (scale * (log_scale * rot_a - cos_angle) + 1) / safe_z_sq)
    c = torch.where(small, c_series, (a - scale * rot_a + log_scale * scale * rot_b) / safe_z_sq)
    return a, b, c


def so3_exp(
    phi: Tensor,  # [..., 3] rotation vectors (axis * angle, rad)
) -> Tensor:  # [..., 3, 3]
    """Rotation matrices ``exp(skew(phi))``."""
    _check("phi", phi, (3,), "[..., 3]")
    a, b, _ = _so3_coefficients((phi * phi).sum(-1))
    k = skew(phi)
    return _eye3(phi) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(
    rot: Tensor,  # [..., 3, 3]
) -> Tensor:  # [..., 3] rotation vectors, angle in [0, pi]
    """Inverse of :func:`so3_exp`, accurate up to an angle of pi."""
    _check("rot", rot, (3, 3), "[..., 3, 3]")
    # The antisymmetric part holds sin(t) * axis, the trace cos(t).
    sin_axis = 0.5 * torch.stack(
        [rot[..., 2, 1] - rot[..., 1, 2], rot[..., 0, 2] - rot[..., 2, 0], rot[..., 1, 0] - rot[..., 0, 1]], dim=-1
    )
    cos_angle = 0.5 * (rot.diagonal(dim1=-2, dim2=-1).sum(-1) - 1)
    sin_sq = (sin_axis * sin_axis).sum(-1)
    small = (sin_sq < SMALL_ANGLE**2) & (cos_angle > 0)
    near_pi = cos_angle <= 0
    sin_angle = torch.where(small, 1.0, sin_sq).sqrt()
    angle = torch.atan2(sin_angle, cos_angle)
    # Up to pi/2: phi = t / sin(t) * sin_axis, with t / sin t = asin(s) / s as a series in s^2 near 0.
    ratio = torch.where(small, 1 + sin_sq / 6 + 3 * sin_sq**2 / 40, angle / torch.where(near_pi, 1.0, sin_angle))
    # Beyond pi/2 sin(t) -> 0 loses the axis; (R + R^T) / 2 - cos(t) I = (1 - cos t) axis axis^T keeps it.
    # Its largest diagonal entry picks the best-conditioned column; sin_axis fixes the sign. Elsewhere
    # a half turn about x stands in, so this branch never divides by zero, not even in the backward pass.
    half_turn = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=rot.dtype, device=rot.device))
    rot_pi = torch.where(near_pi[..., None, None], rot, half_turn)
    cos_pi = torch.where(near_pi, cos_angle, -1.0)
    outer = 0.5 * (rot_pi + rot_pi.transpose(-1, -2)) - cos_pi[..., None, None] * _eye3(rot)
    best = outer.diagonal(dim1=-2, dim2=-1).argmax(-1)
    column = torch.take_along_dim(outer, best[..., None, None], dim=-1)[..., 0]
    axis = column / torch.linalg.vector_norm(column, dim=-1, keepdim=True)
    axis = axis * torch.where((axis * sin_axis).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    return torch.where(near_pi[..., None], angle[..., None] * axis, ratio[..., None] * sin_axis)


def se3_exp(
    xi: Tensor,  # [..., 6] twists (rho, phi)
) -> Tensor:  # [..., 4, 4]
    """Rigid transforms ``exp(xi^)``."""
    _check("xi", xi, (6,), "an SE(3) tangent [..., 6] (rho, phi)")
    rho, phi = xi[..., :3], xi[..., 3:]
    a, b, c = (coefficient[..., None, None] for coefficient in _so3_coefficients((phi * phi).sum(-1)))
    k = skew(phi)
    k_sq = k @ k
    eye = _eye3(xi)
    translation = ((eye + b * k + c * k_sq) @ rho[..., None])[..., 0]
    return _homogeneous(eye + a * k + b * k_sq, translation)


def se3_log(
    pose: Tensor,  # [..., 4, 4]
) -> Tensor:  # [..., 6] twists (rho, phi), angle in [0, pi]
    """Inverse of :func:`se3_exp`."""
    _check("pose", pose, (4, 4), "[..., 4, 4]")
    phi = so3_log(pose[..., :3, :3])
    d = _se3_inverse_jacobian_coefficient((phi * phi).sum(-1))[..., None, None]
    k = skew(phi)
    v_inv = _eye3(pose) - 0.5 * k + d * (k @ k)
    return torch.cat([(v_inv @ pose[..., :3, 3:])[..., 0], phi], dim=-1)


def sim3_exp(
    xi: Tensor,  # [..., 7] (rho, phi, sigma)
) -> Tensor:  # [..., 4, 4] [[e^sigma R, t], [0, 1]]
    """Similarity transforms ``exp(xi^)``; ``sigma`` is the log-scale."""
    _check("xi", xi, (7,), "a Sim(3) tangent [..., 7] (rho, phi, sigma)")
    rho, phi, sigma = xi[..., :3], xi[..., 3:6], xi[..., 6]
    angle_sq = (phi * phi).sum(-1)
    rot_a, rot_b, _ = (coefficient[..., None, None] for coefficient in _so3_coefficients(angle_sq))
    a, b, c = (coefficient[..., None, None] for coefficient in _sim3_coefficients(sigma, angle_sq))
    k = skew(phi)
    k_sq = k @ k
    eye = _eye3(xi)
    translation = ((a * eye + b * k + c * k_sq) @ rho[..., None])[..., 0]
    return _homogeneous(sigma.exp()[..., None, None] * (eye + rot_a * k + rot_b * k_sq), translation)


def sim3_log(
    transform: Tensor,  # [..., 4, 4] [[s R, t], [0, 1]]
) -> Tensor:  # [..., 7] (rho, phi, sigma), angle in [0, pi]
    """Inverse of :func:`sim3_exp`."""
    _check("transform", transform, (4, 4), "[..., 4, 4]")
    scaled_rot = transform[..., :3, :3]
    # ||s R||_F = s sqrt(3) for any rotation R.
    scale = ((scaled_rot * scaled_rot).sum((-2, -1)) / 3).sqrt()
    sigma = scale.log()
    phi = so3_log(scaled_rot / scale[..., None, None])
    a, b, c = (coefficient[..., None, None] for coefficient in _sim3_coefficients(sigma, (phi * phi).sum(-1)))
    k = skew(phi)
    w = a * _eye3(transform) + b * k + c * (k @ k)
    rho = torch.linalg.solve(w, transform[..., :3, 3:])[..., 0]
    return torch.cat([rho, phi, sigma[..., None]], dim=-1)


def compose(
    a: Tensor,  # [..., 4, 4]
    b: Tensor,  # [..., 4, 4]
) -> Tensor:  # [..., 4, 4]
    """``a @ b``: apply ``b`` first (e.g. ``T_wc = compose(T_wk, T_kc)``)."""
    _check("a", a, (4, 4), "[..., 4, 4]")
    _check("b", b, (4, 4), "[..., 4, 4]")
    _broadcast("compose", a.shape[:-2], b.shape[:-2])
    return a @ b


def invert_se3(
    pose: Tensor,  # [..., 4, 4]
) -> Tensor:  # [..., 4, 4]
    """Exact inverse of rigid transforms, ``[[R^T, -R^T t], [0, 1]]``."""
    _check("pose", pose, (4, 4), "[..., 4, 4]")
    rot_t = pose[..., :3, :3].transpose(-1, -2)
    return _homogeneous(rot_t, -(rot_t @ pose[..., :3, 3:])[..., 0])


def invert_sim3(
    transform: Tensor,  # [..., 4, 4] [[s R, t], [0, 1]]
) -> Tensor:  # [..., 4, 4]
    """Exact inverse of similarity transforms, ``[[R^T / s, -R^T t / s], [0, 1]]``."""
    _check("transform", transform, (4, 4), "[..., 4, 4]")
    scaled_rot = transform[..., :3, :3]
    # (s R)^-1 = (s R)^T / s^2, and ||s R||_F^2 = 3 s^2.
    inverse_linear = scaled_rot.transpose(-1, -2) / ((scaled_rot * scaled_rot).sum((-2, -1)) / 3)[..., None, None]
    return _homogeneous(inverse_linear, -(inverse_linear @ transform[..., :3, 3:])[..., 0])


def transform_points(
    transform: Tensor,  # [..., 4, 4]
    points: Tensor,  # [..., N, 3]
) -> Tensor:  # [..., N, 3]
    """Apply (batches of) 4x4 transforms to point sets: ``p' = M p + t`` for ``[[M, t], [0, 1]]``."""
    _check("transform", transform, (4, 4), "[..., 4, 4]")
    _check("points", points, (3,), "[..., N, 3]")
    assert points.ndim >= 2, f"points are [..., N, 3], got shape {tuple(points.shape)}"
    _broadcast("transform_points", transform.shape[:-2], points.shape[:-2])
    return points @ transform[..., :3, :3].transpose(-1, -2) + transform[..., None, :3, 3]


def _pinhole(
    intrinsics: Tensor,  # [..., 3, 3] K or [..., 4] (fx, fy, cx, cy)
    dtype: torch.dtype,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:  # fx, fy, cx, cy, each [...]
    """fx, fy, cx, cy from either form of intrinsics, cast to the dtype of the data they act on."""
    assert isinstance(intrinsics, Tensor), f"intrinsics must be a torch.Tensor, got {type(intrinsics).__name__}"
    k = intrinsics.to(dtype)
    if k.ndim >= 2 and k.shape[-2:] == (3, 3):
        return k[..., 0, 0], k[..., 1, 1], k[..., 0, 2], k[..., 1, 2]
    if k.ndim >= 1 and k.shape[-1] == 4:
        fx, fy, cx, cy = k.unbind(-1)
        return fx, fy, cx, cy
    raise ValueError(f"intrinsics are K [..., 3, 3] or (fx, fy, cx, cy) [..., 4], got shape {tuple(k.shape)}")


def project(
    points_cam: Tensor,  # [..., 3] camera frame
    intrinsics: Tensor,  # [..., 3, 3] K or [..., 4] (fx, fy, cx, cy); leading dims broadcast with points'
) -> tuple[Tensor, Tensor]:  # uv [..., 2] (u, v) pixels, depth [...] (z)
    """Pinhole projection, as :func:`ggd_flow.geometry.project`: ``|z| < DEPTH_GUARD`` divides by ``DEPTH_GUARD``."""
    _check("points_cam", points_cam, (3,), "[..., 3]")
    fx, fy, cx, cy = _pinhole(intrinsics, points_cam.dtype)
    _broadcast("project", points_cam.shape[:-1], fx.shape)
    x, y, z = points_cam.unbind(-1)
    safe_z = torch.where(z.abs() < DEPTH_GUARD, DEPTH_GUARD, z)
    return torch.stack([fx * x / safe_z + cx, fy * y / safe_z + cy], dim=-1), z


def project_jacobian(
    points_cam: Tensor,  # [..., 3] camera frame
    fx: float | Tensor,  # scalar or [...] broadcasting with the points' leading dims
    fy: float | Tensor,  # scalar or [...]
) -> Tensor:  # [..., 2, 3] d(u, v) / d(x, y, z)
    """Jacobian of :func:`project`'s ``uv`` with respect to the camera-frame point."""
    _check("points_cam", points_cam, (3,), "[..., 3]")
    fx = torch.as_tensor(fx, dtype=points_cam.dtype, device=points_cam.device)
    fy = torch.as_tensor(fy, dtype=points_cam.dtype, device=points_cam.device)
    _broadcast("project_jacobian", points_cam.shape[:-1], fx.shape, fy.shape)
    x, y, z = points_cam.unbind(-1)
    inv_z = 1 / torch.where(z.abs() < DEPTH_GUARD, DEPTH_GUARD, z)
    x, y, inv_z, fx, fy = torch.broadcast_tensors(x, y, inv_z, fx, fy)
    zero = torch.zeros_like(x)
    row_u = torch.stack([fx * inv_z, zero, -fx * x * inv_z**2], dim=-1)
    row_v = torch.stack([zero, fy * inv_z, -fy * y * inv_z**2], dim=-1)
    return torch.stack([row_u, row_v], dim=-2)


def _pixel_rays(
    uv: Tensor,  # [..., 2]
    intrinsics: Tensor,  # [..., 3, 3] or [..., 4]
    per_pixel: Tensor,  # [...] depth or inverse depth, only checked for shape and dtype here
    name: str,
) -> Tensor:  # [..., 3] camera-frame rays with z = 1
    """The rays through pixels ``uv``; checks the arguments both backprojections share."""
    _check("uv", uv, (2,), "[..., 2]")
    assert isinstance(per_pixel, Tensor) and per_pixel.dtype == uv.dtype, (
        f"{name} must be a tensor of uv's dtype {uv.dtype}, got {getattr(per_pixel, 'dtype', type(per_pixel))}"
    )
    fx, fy, cx, cy = _pinhole(intrinsics, uv.dtype)
    _broadcast(f"backproject ({name})", uv.shape[:-1], per_pixel.shape, fx.shape)
    u, v = uv.unbind(-1)
    x, y = torch.broadcast_tensors((u - cx) / fx, (v - cy) / fy)
    return torch.stack([x, y, torch.ones_like(x)], dim=-1)


def backproject(
    uv: Tensor,  # [..., 2] pixels (u, v)
    depth: Tensor,  # [...] z, metres; broadcasts with uv's leading dims
    intrinsics: Tensor,  # [..., 3, 3] K or [..., 4] (fx, fy, cx, cy)
) -> Tensor:  # [..., 3] camera-frame points
    """Pixels at given depths to camera-frame points (the inverse of :func:`project`)."""
    return _pixel_rays(uv, intrinsics, depth, "depth") * depth[..., None]


def backproject_inverse_depth(
    uv: Tensor,  # [..., 2] pixels (u, v)
    inverse_depth: Tensor,  # [...] 1 / z, 1 / metres, > 0 (0 gives points at infinity)
    intrinsics: Tensor,  # [..., 3, 3] K or [..., 4] (fx, fy, cx, cy)
) -> Tensor:  # [..., 3] camera-frame points
    """:func:`backproject` for the inverse-depth parametrisation of dense bundle adjustment."""
    return _pixel_rays(uv, intrinsics, inverse_depth, "inverse_depth") / inverse_depth[..., None]


def umeyama_alignment(
    source: Tensor,  # [..., N, 3]
    target: Tensor,  # [..., N, 3]
    with_scale: bool,
) -> tuple[Tensor, Tensor, Tensor]:  # rotation [..., 3, 3], translation [..., 3], scale [...]
    """Least-squares ``(R, t, s)`` minimising ``sum ||target - (s R source + t)||^2`` (Umeyama 1991).

    The sign correction keeps ``R`` a proper rotation when the best orthogonal fit is a reflection;
    ``s`` is 1 without ``with_scale``. Unlike :func:`ggd_flow.geometry.umeyama_alignment` it does
    not check for degenerate (coincident or collinear) points, which would need a device sync:
    their ``R`` is arbitrary and ``s`` may be inf or NaN.
    """
    _check("source", source, (3,), "[..., N, 3]")
    assert source.ndim >= 2, f"source is [..., N, 3], got shape {tuple(source.shape)}"
    _check("target", target, (3,), "[..., N, 3]")
    assert target.shape == source.shape, (
        f"target must match source {tuple(source.shape)}, got shape {tuple(target.shape)}"
    )
    count = source.shape[-2]
    if count < 3:
        raise ValueError(f"umeyama_alignment needs at least 3 point pairs, got shape {tuple(source.shape)}")
    mean_source, mean_target = source.mean(-2), target.mean(-2)
    centred_source, centred_target = source - mean_source[..., None, :], target - mean_target[..., None, :]
    covariance = centred_target.transpose(-1, -2) @ centred_source / count
    u, singular, vt = torch.linalg.svd(covariance)
    last = torch.where(torch.linalg.det(u) * torch.linalg.det(vt) < 0, -1.0, 1.0)
    sign = torch.cat([torch.ones_like(singular[..., :2]), last[..., None]], dim=-1)
    rotation = (u * sign[..., None, :]) @ vt
    if with_scale:
        variance_source = (centred_source * centred_source).sum((-2, -1)) / count
        scale = (singular * sign).sum(-1) / variance_source
    else:
        scale = torch.ones_like(singular[..., 0])
    translation = mean_target - scale[..., None] * (rotation @ mean_source[..., None])[..., 0]
    return rotation, translation, scale
