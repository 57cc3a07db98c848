"""EWA projection of 3D Gaussians to the image, following gsplat 1.5.3's forward rules (pinhole).

Written from the rules (gsplat's ``fully_fused_projection``, CUDA kernel and its pure-torch
reference ``_fully_fused_projection``), not copied; ``tests/test_mapping_rasterize.py`` compares it
with that reference. For one camera with world-to-camera ``[R | t]`` and ``K``:

* ``Sigma = (R_g S)(R_g S)^T`` with ``R_g`` from the normalised quaternion and ``S = diag(scales)``;
  in the camera frame ``mu_c = R mu + t``, ``Sigma_c = R Sigma R^T``.
* ``J = [[fx / z, 0, -fx tx / z^2], [0, fy / z, -fy ty / z^2]]`` where ``tx = z clamp(x / z, -lim_x-,
  lim_x+)`` (likewise ``ty``): gsplat clamps the point to 1.3x the half field of view before it
  linearises, ``lim_x+ = (W - cx') / fx + 0.3 W / (2 fx)``, ``lim_x- = cx' / fx + 0.3 W / (2 fx)``.
* ``Sigma_2D = J Sigma_c J^T + eps2d I`` (EWA splatting, eps2d = 0.3 px^2), conic = ``Sigma_2D^-1`` as
  ``(a, b, c)`` for ``[[a, b], [b, c]]``; the determinant is clamped at 1e-10.
* Radii (gsplat 1.5.x): per axis, ``r_x = ceil(e sqrt(Sigma_2D[0, 0]))``, ``r_y = ceil(e sqrt(Sigma_2D[1, 1]))``
  with ``e = 3.33``; with ``opacities`` (as gsplat's ``rasterization`` passes them to the CUDA kernel)
  ``e = min(3.33, sqrt(2 ln(255 o)))`` and a Gaussian with ``o < 1/255`` is culled. Outside this box
  ``o exp(-sigma) < 1/255`` (the quadratic form is at least the marginal's ``dx^2 / (2 Sigma_2D[0, 0])``), so
  the box never cuts off a visible contribution: it only decides which tiles are visited.
* Culled (``radii == 0``, both axes): ``z <= near`` or ``z >= far``, ``det <= 0``, or the box does not
  overlap the image.

**Pixel centres.** This project puts pixel centres at integer coordinates (:mod:`ggd_flow.geometry`);
gsplat samples pixel ``(row i, column j)`` at ``(j + 0.5, i + 0.5)``. The two frames differ by a shift of
0.5 px: for the same camera gsplat's ``K`` has ``cx' = cx + 0.5``, ``cy' = cy + 0.5``
(:func:`gsplat_intrinsics`). Here ``K`` is the project's and ``means2d`` are in the project's frame
(``means2d = gsplat means2d - 0.5``, i.e. what :func:`ggd_flow.geometry_torch.project` gives); the
field-of-view clamp and the image-overlap test are evaluated in gsplat's frame, so radii, conics and
culling are gsplat's exactly.

Quaternions here are the Gaussians' ``(w, x, y, z)`` (gsplat's and the 3DGS ``.ply`` ``rot_0..3``
order), not the TUM ``(x, y, z, w)`` order of camera poses.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ggd_flow.geometry_torch import invert_se3

EPS2D = 0.3
"""px^2 added to the diagonal of every 2D covariance (gsplat's default ``eps2d``)."""
NEAR_PLANE = 0.01
FAR_PLANE = 1e10
RADIUS_SIGMAS = 3.33
"""Extent of the screen-space box in marginal standard deviations (gsplat 1.5.x)."""
ALPHA_THRESHOLD = 1.0 / 255.0
"""Contributions with alpha below this are skipped (gsplat's ``ALPHA_THRESHOLD``)."""
DET_FLOOR = 1e-10


class Projection(NamedTuple):
    """Per-Gaussian screen-space quantities; unpacks as ``means2d, depths, conics, radii``."""

    means2d: Tensor  # [N, 2] (u, v), project pixel frame (centres at integers); unspecified where radii == 0
    depths: Tensor  # [N] camera-frame z
    conics: Tensor  # [N, 3] (a, b, c) of the inverse 2D covariance [[a, b], [b, c]]
    radii: Tensor  # [N, 2] int32 (r_x, r_y) in px, 0 = culled


def _check(name: str, tensor: Tensor, shape: tuple, dtype: torch.dtype | None = None) -> None:
    """Assert a floating tensor of exactly ``shape`` (``None`` entries match anything)."""
    assert isinstance(tensor, Tensor), f"{name} must be a torch.Tensor of shape {shape}, got {type(tensor).__name__}"
    ok = tensor.ndim == len(shape) and all(s is None or s == t for s, t in zip(shape, tensor.shape))
    assert ok, f"{name} must have shape {tuple('N' if s is None else s for s in shape)}, got {tuple(tensor.shape)}"
    assert tensor.is_floating_point(), f"{name} must be a floating tensor, got dtype {tensor.dtype}"
    if dtype is not None:
        assert tensor.dtype == dtype, f"{name} must have the dtype of means ({dtype}), got {tensor.dtype}"


def check_image_size(width: int, height: int) -> None:
    assert isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0, (
        f"width and height must be positive ints, got {width!r}, {height!r}"
    )


def quat_wxyz_to_rotation(
    quats: Tensor,  # [..., 4] (w, x, y, z), any norm > 0
) -> Tensor:  # [..., 3, 3]
    """Rotation matrices of normalised ``(w, x, y, z)`` quaternions (Hamilton)."""
    q = quats / torch.linalg.vector_norm(quats, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def gaussian_rotations(
    quats: Tensor,  # [N, 4] (w, x, y, z) or [N, 3, 3] rotation matrices
) -> Tensor:  # [N, 3, 3]
    if quats.ndim == 3:
        return quats
    return quat_wxyz_to_rotation(quats)


def covariances(
    quats: Tensor,  # [N, 4] (w, x, y, z) or [N, 3, 3] rotation matrices
    scales: Tensor,  # [N, 3] standard deviations along the Gaussian's axes (not logs)
) -> Tensor:  # [N, 3, 3] world-frame covariances R diag(s^2) R^T
    m = gaussian_rotations(quats) * scales[:, None, :]
    return m @ m.transpose(-1, -2)


def world_to_camera_matrix(
    camera_to_world: Tensor | None,  # [4, 4]
    world_to_camera: Tensor | None,  # [4, 4]
    dtype: torch.dtype,
    device: torch.device,
) -> Tensor:  # [4, 4] world-to-camera in dtype
    """The view matrix from exactly one of the two forms (a rigid inverse, :func:`invert_se3`, in the pose's dtype)."""
    assert (camera_to_world is None) != (world_to_camera is None), "give exactly one of camera_to_world and world_to_camera"
    if world_to_camera is None:
        _check("camera_to_world", camera_to_world, (4, 4))
        world_to_camera = invert_se3(camera_to_world)
    else:
        _check("world_to_camera", world_to_camera, (4, 4))
    return world_to_camera.to(device=device, dtype=dtype)


def gsplat_intrinsics(
    intrinsics: Tensor,  # [3, 3] K in the project's frame (pixel centres at integers)
) -> Tensor:  # [3, 3] K for gsplat (pixel centres at +0.5)
    """The same camera in gsplat's pixel frame: ``cx + 0.5``, ``cy + 0.5``."""
    _check("K", intrinsics, (3, 3))
    shift = torch.zeros_like(intrinsics)
    shift[0, 2] = 0.5
    shift[1, 2] = 0.5
    return intrinsics + shift


def project_gaussians(
    means: Tensor,  # [N, 3] world frame
    quats: Tensor,  # [N, 4] (w, x, y, z), or [N, 3, 3] rotation matrices
    scales: Tensor,  # [N, 3] standard deviations (not logs)
    camera_to_world: Tensor | None,  # [4, 4] (the project's pose convention); None if world_to_camera is given
    K: Tensor,  # [3, 3] project pixel frame (ggd_flow.geometry)
    width: int,
    height: int,
    *,
    world_to_camera: Tensor | None = None,  # [4, 4], instead of camera_to_world
    opacities: Tensor | None = None,  # [N]; given, radii use gsplat's opacity-aware extent and cull o < 1/255
    near: float = NEAR_PLANE,
    far: float = FAR_PLANE,
    eps2d: float = EPS2D,
) -> Projection:
    """Project Gaussians as gsplat 1.5.3's ``fully_fused_projection`` (pinhole, ``calc_compensations=False``).

    Differentiable in means, quats, scales, the pose and K (radii are integers, without gradient).
    Returns means2d in the project's pixel frame (see the module docstring); pose and K are cast to
    the dtype of ``means``; quats, scales and opacities must have it.
    """
    _check("means", means, (None, 3))
    n, dtype, device = means.shape[0], means.dtype, means.device
    if quats.ndim == 3:
        _check("quats (rotation matrices)", quats, (n, 3, 3), dtype)
    else:
        _check("quats", quats, (n, 4), dtype)
    _check("scales", scales, (n, 3), dtype)
    _check("K", K, (3, 3))
    if opacities is not None:
        _check("opacities", opacities, (n,), dtype)
    check_image_size(width, height)
    view = world_to_camera_matrix(camera_to_world, world_to_camera, dtype, device)
    k = K.to(device=device, dtype=dtype)
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]

    rot, trans = view[:3, :3], view[:3, 3]
    means_c = means @ rot.T + trans  # [N, 3]
    covars_c = rot @ covariances(quats, scales) @ rot.T  # [N, 3, 3]
    x, y, z = means_c.unbind(-1)
    in_range = (z > near) & (z < far)
    safe_z = torch.where(in_range, z, torch.ones_like(z))  # culled rows stay finite, so do their gradients

    # Linearisation point clamped to 1.3x the half field of view, in gsplat's pixel frame (cx + 0.5).
    tan_fov_x, tan_fov_y = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos = (width - (cx + 0.5)) / fx + 0.3 * tan_fov_x
    lim_x_neg = (cx + 0.5) / fx + 0.3 * tan_fov_x
    lim_y_pos = (height - (cy + 0.5)) / fy + 0.3 * tan_fov_y
    lim_y_neg = (cy + 0.5) / fy + 0.3 * tan_fov_y
    tx = safe_z * torch.minimum(torch.maximum(x / safe_z, -lim_x_neg), lim_x_pos)
    ty = safe_z * torch.minimum(torch.maximum(y / safe_z, -lim_y_neg), lim_y_pos)
    zero = torch.zeros_like(x)
    jac = torch.stack(
        [fx / safe_z, zero, -fx * tx / safe_z**2, zero, fy / safe_z, -fy * ty / safe_z**2], dim=-1
    ).reshape(n, 2, 3)
    cov2d = jac @ covars_c @ jac.transpose(-1, -2)  # [N, 2, 2]
    c00 = cov2d[:, 0, 0] + eps2d
    c11 = cov2d[:, 1, 1] + eps2d
    c01 = 0.5 * (cov2d[:, 0, 1] + cov2d[:, 1, 0])
    det_raw = c00 * c11 - c01 * c01
    det = det_raw.clamp(min=DET_FLOOR)
    conics = torch.stack([c11 / det, -c01 / det, c00 / det], dim=-1)
    means2d = torch.stack([fx * x / safe_z + cx, fy * y / safe_z + cy], dim=-1)

    with torch.no_grad():
        valid = in_range & (det_raw > 0)
        extent = torch.full_like(z, RADIUS_SIGMAS)
        if opacities is not None:
            valid &= opacities >= ALPHA_THRESHOLD
            extent = torch.minimum(extent, torch.sqrt(2.0 * torch.log(opacities.clamp(min=ALPHA_THRESHOLD) / ALPHA_THRESHOLD)))
        radius = torch.stack(
            [torch.ceil(extent * c00.clamp(min=0).sqrt()), torch.ceil(extent * c11.clamp(min=0).sqrt())], dim=-1
        )
        valid &= (radius > 0).any(-1)
        centre = means2d + 0.5  # gsplat's frame for the overlap test
        inside = (
            (centre[:, 0] + radius[:, 0] > 0) & (centre[:, 0] - radius[:, 0] < width)
            & (centre[:, 1] + radius[:, 1] > 0) & (centre[:, 1] - radius[:, 1] < height)
        )
        valid &= inside
        radii = torch.where(valid[:, None], radius, torch.zeros_like(radius)).to(torch.int32)
    return Projection(means2d, z, conics, radii)

