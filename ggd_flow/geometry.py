"""The one place that fixes coordinate conventions for all of ggd-flow.

* A pose is **camera-to-world**: a 4x4 homogeneous matrix ``T_wc`` (float64, metres) that maps a
  point in camera coordinates to world coordinates, ``p_w = T_wc @ p_c``. Trajectories are
  ``[N, 4, 4]`` arrays of such matrices. This is also what TUM ``groundtruth.txt`` stores.
* The camera frame is OpenCV's: x right, y down, z forward (optical axis). Pixel ``(u, v)`` has
  ``u`` along image columns, ``v`` along rows; the centre of the top-left pixel is ``(0, 0)``.
* Intrinsics are ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` for the image size actually stored
  in the artifact (resizing scales them, see :func:`scale_intrinsics`).
* Quaternions follow TUM's file order ``qx qy qz qw`` (Hamilton, unit norm).
* Depth is the z coordinate in the camera frame (not the ray length), metres; 0 means unknown.
* Lie tangents: an SE(3) twist is ``xi = (rho, phi)`` ``[..., 6]``, translation part first, then the
  rotation vector (axis * angle, rad), and ``T = exp(xi^)``. A Sim(3) tangent appends the log-scale,
  ``xi = (rho, phi, sigma)`` ``[..., 7]``, for ``T = [[e^sigma R, t], [0, 1]]``. Logs return angles in [0, pi].

Pure numpy, no file I/O. :mod:`ggd_flow.geometry_torch` is the batched torch twin; the functions
here are its float64 references.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

TUM_DEPTH_SCALE = 5000.0
"""TUM RGB-D depth PNGs store ``depth_m * 5000`` as uint16 (0 = no measurement)."""


def quat_to_rotation(quat_xyzw: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[..., 4]`` (x, y, z, w) to rotation matrices ``[..., 3, 3]``."""
    q = np.asarray(quat_xyzw, dtype=np.float64)
    assert q.shape[-1] == 4, f"quaternion must end in 4 components, got shape {q.shape}"
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rot = np.empty(q.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1 - 2 * (y * y + z * z)
    rot[..., 0, 1] = 2 * (x * y - z * w)
    rot[..., 0, 2] = 2 * (x * z + y * w)
    rot[..., 1, 0] = 2 * (x * y + z * w)
    rot[..., 1, 1] = 1 - 2 * (x * x + z * z)
    rot[..., 1, 2] = 2 * (y * z - x * w)
    rot[..., 2, 0] = 2 * (x * z - y * w)
    rot[..., 2, 1] = 2 * (y * z + x * w)
    rot[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return rot


def rotation_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` to unit quaternions ``[..., 4]`` (x, y, z, w), w >= 0."""
    r = np.asarray(rot, dtype=np.float64)
    assert r.shape[-2:] == (3, 3), f"rotation must end in 3x3, got shape {r.shape}"
    flat = r.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        # Shepperd's method: pick the largest diagonal term for numerical stability.
        trace = np.trace(m)
        if trace > 0:
            s = 2.0 * np.sqrt(1.0 + trace)
            out[i] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
            out[i] = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
        elif m[1, 1] > m[2, 2]:
            s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
            out[i] = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
        else:
            s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
            out[i] = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out *= np.where(out[:, 3:4] < 0, -1.0, 1.0)
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out.reshape(r.shape[:-2] + (4,))


def pose_from_tum(tum_row: np.ndarray) -> np.ndarray:
    """TUM rows ``[..., 7]`` (tx ty tz qx qy qz qw) to camera-to-world poses ``[..., 4, 4]``."""
    row = np.asarray(tum_row, dtype=np.float64)
    assert row.shape[-1] == 7, f"a TUM pose has 7 values (tx ty tz qx qy qz qw), got shape {row.shape}"
    pose = np.zeros(row.shape[:-1] + (4, 4))
    pose[..., :3, :3] = quat_to_rotation(row[..., 3:])
    pose[..., :3, 3] = row[..., :3]
    pose[..., 3, 3] = 1.0
    return pose


def pose_to_tum(pose: np.ndarray) -> np.ndarray:
    """Camera-to-world poses ``[..., 4, 4]`` to TUM rows ``[..., 7]`` (tx ty tz qx qy qz qw)."""
    p = np.asarray(pose, dtype=np.float64)
    assert p.shape[-2:] == (4, 4), f"a pose is 4x4, got shape {p.shape}"
    return np.concatenate([p[..., :3, 3], rotation_to_quat(p[..., :3, :3])], axis=-1)


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``[..., 4, 4]`` (exact, using R^T)."""
    p = np.asarray(pose, dtype=np.float64)
    assert p.shape[-2:] == (4, 4), f"a pose is 4x4, got shape {p.shape}"
    inv = np.zeros_like(p)
    rot_t = np.swapaxes(p[..., :3, :3], -1, -2)
    inv[..., :3, :3] = rot_t
    inv[..., :3, 3] = -np.einsum("...ij,...j->...i", rot_t, p[..., :3, 3])
    inv[..., 3, 3] = 1.0
    return inv


SMALL_ANGLE = 1e-2
"""Rotation angle (rad) below which the exp/log coefficients switch to Taylor series: their closed
forms are 0/0 at zero and lose digits near it, while the series stay accurate and differentiable."""

SMALL_SIM3 = 1e-1
"""Bound on |sigma| (for ``(e^sigma - 1)/sigma``) and on |(sigma, angle)| (for the other Sim(3)
coefficients) below which the Sim(3) coefficients use :data:`SIM3_SERIES_TERMS` series terms."""

SIM3_SERIES_TERMS = 12
"""Terms of the Sim(3) coefficient series; below :data:`SMALL_SIM3` the first omitted one is under 1e-17."""


def _skew(v: np.ndarray) -> np.ndarray:
    """Vectors ``[..., 3]`` to the cross-product matrices ``[..., 3, 3]`` (``_skew(v) @ w == v x w``)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)], axis=-2
    )


def _so3_coefficients(angle_sq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``sin t / t``, ``(1 - cos t) / t^2``, ``(t - sin t) / t^3`` of ``angle_sq = t^2`` ``[...]``.

    With ``K = skew(phi)``: ``exp(K) = I + A K + B K^2`` and the left Jacobian (the translation part
    of the SE(3) exponential) is ``V = I + B K + C K^2``.
    """
    small = angle_sq < SMALL_ANGLE**2
    safe_sq = np.where(small, 1.0, angle_sq)  # keeps the closed forms away from 0/0
    angle = np.sqrt(safe_sq)
    a = np.where(small, 1 - angle_sq / 6 + angle_sq**2 / 120, np.sin(angle) / angle)
    b = np.where(small, 0.5 - angle_sq / 24 + angle_sq**2 / 720, (1 - np.cos(angle)) / safe_sq)
    c = np.where(small, 1 / 6 - angle_sq / 120 + angle_sq**2 / 5040, (angle - np.sin(angle)) / (safe_sq * angle))
    return a, b, c


def _se3_inverse_jacobian_coefficient(angle_sq: np.ndarray) -> np.ndarray:
    """``D`` with ``V^-1 = I - K / 2 + D K^2``: ``(1 - (t / 2) cot(t / 2)) / t^2`` of ``angle_sq`` ``[...]``."""
    small = angle_sq < SMALL_ANGLE**2
    safe_sq = np.where(small, 1.0, angle_sq)
    half = np.sqrt(safe_sq) / 2
    series = 1 / 12 + angle_sq / 720 + angle_sq**2 / 30240
    return np.where(small, series, (1 - half * np.cos(half) / np.sin(half)) / safe_sq)


def _sim3_coefficients(log_scale: np.ndarray, angle_sq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``a, b, c`` ``[...]`` of the Sim(3) translation Jacobian ``W = a I + b K + c K^2``.

    ``W = sum_n (sigma I + K)^n / (n + 1)!`` is the integral over s in [0, 1] of
    ``e^(s sigma) exp(s K)``; in closed form, with ``A, B`` from :func:`_so3_coefficients`,
    ``a = (e^sigma - 1) / sigma``, ``b = (e^sigma (sigma A - cos t) + 1) / (sigma^2 + t^2)`` and
    ``c = (a - e^sigma A + sigma e^sigma B) / (sigma^2 + t^2)``.
    """
    small_scale = np.abs(log_scale) < SMALL_SIM3
    small = log_scale**2 + angle_sq < SMALL_SIM3**2
    # Series: (sigma I + K)^n = P I + Q K + R K^2, and K^3 = -t^2 K gives the recursion below.
    # Inputs outside their branch are zeroed so the unused series stays small and finite.
    sigma = np.where(small_scale, log_scale, 0.0)
    t_sq = np.where(small, angle_sq, 0.0)
    p, q, r = np.ones_like(sigma), np.zeros_like(sigma), np.zeros_like(sigma)
    a_series, b_series, c_series = np.zeros_like(sigma), np.zeros_like(sigma), np.zeros_like(sigma)
    factorial = 1.0
    for n in range(SIM3_SERIES_TERMS):
        factorial *= n + 1
        a_series, b_series, c_series = a_series + p / factorial, b_series + q / factorial, c_series + r / factorial
        p, q, r = sigma * p, sigma * q + p - t_sq * r, sigma * r + q
    safe_sigma = np.where(small_scale, 1.0, log_scale)
    a = np.where(small_scale, a_series, np.expm1(safe_sigma) / safe_sigma)
    rot_a, rot_b, _ = _so3_coefficients(angle_sq)
    cos_angle = 1 - angle_sq * rot_b  # cos t from t^2: the torch twin needs finite gradients at t = 0
    safe_z_sq = np.where(small, 1.0, log_scale**2 + angle_sq)
    scale = np.exp(log_scale)
    b = np.where(small, b_series, (scale * (log_scale * rot_a - cos_angle) + 1) / safe_z_sq)
    c = np.where(small, c_series, (a - scale * rot_a + log_scale * scale * rot_b) / safe_z_sq)
    return a, b, c


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation vectors ``[..., 3]`` (axis * angle, rad) to rotation matrices ``[..., 3, 3]``."""
    p = np.asarray(phi, dtype=np.float64)
    assert p.shape[-1:] == (3,), f"a rotation vector has 3 components, got shape {p.shape}"
    a, b, _ = _so3_coefficients(np.sum(p * p, axis=-1))
    k = _skew(p)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` to rotation vectors ``[..., 3]`` with angle in [0, pi]."""
    r = np.asarray(rot, dtype=np.float64)
    assert r.shape[-2:] == (3, 3), f"rotation must end in 3x3, got shape {r.shape}"
    # The antisymmetric part holds sin(t) * axis, the trace cos(t).
    sin_axis = 0.5 * np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], axis=-1
    )
    cos_angle = 0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1)
    sin_sq = np.sum(sin_axis * sin_axis, axis=-1)
    small = (sin_sq < SMALL_ANGLE**2) & (cos_angle > 0)
    near_pi = cos_angle <= 0
    sin_angle = np.sqrt(np.where(small, 1.0, sin_sq))
    angle = np.arctan2(sin_angle, cos_angle)
    # Up to pi/2: phi = t / sin(t) * sin_axis, with t / sin t = asin(s) / s as a series in s^2 near 0.
    ratio = np.where(small, 1 + sin_sq / 6 + 3 * sin_sq**2 / 40, angle / np.where(near_pi, 1.0, sin_angle))
    # Beyond pi/2 sin(t) -> 0 loses the axis; (R + R^T) / 2 - cos(t) I = (1 - cos t) axis axis^T keeps it.
    # Its largest diagonal entry picks the best-conditioned column; sin_axis fixes the sign. Elsewhere
    # a half turn about x stands in, so this branch never divides by zero.
    rot_pi = np.where(near_pi[..., None, None], r, np.diag([1.0, -1.0, -1.0]))
    cos_pi = np.where(near_pi, cos_angle, -1.0)
    outer = 0.5 * (rot_pi + np.swapaxes(rot_pi, -1, -2)) - cos_pi[..., None, None] * np.eye(3)
    best = np.argmax(np.diagonal(outer, axis1=-2, axis2=-1), axis=-1)
    column = np.take_along_axis(outer, best[..., None, None], axis=-1)[..., 0]
    axis = column / np.linalg.norm(column, axis=-1, keepdims=True)
    axis = axis * np.where(np.sum(axis * sin_axis, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return np.where(near_pi[..., None], angle[..., None] * axis, ratio[..., None] * sin_axis)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Twists ``[..., 6]`` ``(rho, phi)`` to rigid transforms ``[..., 4, 4]``: ``exp(xi^)``."""
    x = np.asarray(xi, dtype=np.float64)
    assert x.shape[-1:] == (6,), f"an SE(3) tangent vector has 6 components (rho, phi), got shape {x.shape}"
    rho, phi = x[..., :3], x[..., 3:]
    a, b, c = _so3_coefficients(np.sum(phi * phi, axis=-1))
    k = _skew(phi)
    k_sq = k @ k
    a, b, c = a[..., None, None], b[..., None, None], c[..., None, None]
    out = np.zeros(x.shape[:-1] + (4, 4))
    out[..., :3, :3] = np.eye(3) + a * k + b * k_sq
    out[..., :3, 3] = np.einsum("...ij,...j->...i", np.eye(3) + b * k + c * k_sq, rho)
    out[..., 3, 3] = 1.0
    return out


def se3_log(pose: np.ndarray) -> np.ndarray:
    """Rigid transforms ``[..., 4, 4]`` to twists ``[..., 6]`` ``(rho, phi)``, angle in [0, pi]."""
    p = np.asarray(pose, dtype=np.float64)
    assert p.shape[-2:] == (4, 4), f"a pose is 4x4, got shape {p.shape}"
    phi = so3_log(p[..., :3, :3])
    d = _se3_inverse_jacobian_coefficient(np.sum(phi * phi, axis=-1))[..., None, None]
    k = _skew(phi)
    v_inv = np.eye(3) - 0.5 * k + d * (k @ k)
    return np.concatenate([np.einsum("...ij,...j->...i", v_inv, p[..., :3, 3]), phi], axis=-1)


def sim3_exp(xi: np.ndarray) -> np.ndarray:
    """Sim(3) tangent vectors ``[..., 7]`` ``(rho, phi, sigma)`` to ``[[e^sigma R, t], [0, 1]]`` ``[..., 4, 4]``."""
    x = np.asarray(xi, dtype=np.float64)
    assert x.shape[-1:] == (7,), f"a Sim(3) tangent vector has 7 components (rho, phi, sigma), got shape {x.shape}"
    rho, phi, sigma = x[..., :3], x[..., 3:6], x[..., 6]
    angle_sq = np.sum(phi * phi, axis=-1)
    rot_a, rot_b, _ = _so3_coefficients(angle_sq)
    a, b, c = _sim3_coefficients(sigma, angle_sq)
    k = _skew(phi)
    k_sq = k @ k
    w = a[..., None, None] * np.eye(3) + b[..., None, None] * k + c[..., None, None] * k_sq
    out = np.zeros(x.shape[:-1] + (4, 4))
    rot = np.eye(3) + rot_a[..., None, None] * k + rot_b[..., None, None] * k_sq
    out[..., :3, :3] = np.exp(sigma)[..., None, None] * rot
    out[..., :3, 3] = np.einsum("...ij,...j->...i", w, rho)
    out[..., 3, 3] = 1.0
    return out


def sim3_log(transform: np.ndarray) -> np.ndarray:
    """Similarity transforms ``[[s R, t], [0, 1]]`` ``[..., 4, 4]`` to ``(rho, phi, sigma)`` ``[..., 7]``."""
    m = np.asarray(transform, dtype=np.float64)
    assert m.shape[-2:] == (4, 4), f"a Sim(3) transform is 4x4, got shape {m.shape}"
    scaled_rot = m[..., :3, :3]
    # ||s R||_F = s sqrt(3) for any rotation R.
    scale = np.sqrt(np.sum(scaled_rot * scaled_rot, axis=(-2, -1)) / 3)
    sigma = np.log(scale)
    phi = so3_log(scaled_rot / scale[..., None, None])
    a, b, c = _sim3_coefficients(sigma, np.sum(phi * phi, axis=-1))
    k = _skew(phi)
    w = a[..., None, None] * np.eye(3) + b[..., None, None] * k + c[..., None, None] * (k @ k)
    rho = np.linalg.solve(w, m[..., :3, 3:])[..., 0]
    return np.concatenate([rho, phi, sigma[..., None]], axis=-1)


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3x3 pinhole matrix K."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def scale_intrinsics(intrinsics: np.ndarray, scale_x: float, scale_y: float) -> np.ndarray:
    """K ``[3, 3]`` for an image resized by (scale_x, scale_y).

    Pixel centres sit at integer coordinates, so the principal point maps as
    ``c' = (c + 0.5) * s - 0.5``, which keeps resizing and projection consistent.
    """
    k = np.asarray(intrinsics, dtype=np.float64).copy()
    assert k.shape == (3, 3), f"K is 3x3, got shape {k.shape}"
    k[0, 0] *= scale_x
    k[1, 1] *= scale_y
    k[0, 2] = (k[0, 2] + 0.5) * scale_x - 0.5
    k[1, 2] = (k[1, 2] + 0.5) * scale_y - 0.5
    return k


def intrinsics_from_attrs(attrs: Mapping) -> np.ndarray:
    """K ``[3, 3]`` float64 from an artifact's attributes: ``frames.zarr`` stores it under ``intrinsics``
    as a 3x3 nested list, for the stored image size.

    Raises ValueError naming the key when it is missing or not a pinhole K (fx, fy > 0, zero skew,
    last row ``[0, 0, 1]``): :func:`project` and :func:`backproject` read only fx, fy, cx and cy, so
    anything else in K would be silently ignored.
    """
    if "intrinsics" not in attrs:
        raise ValueError(f"attribute 'intrinsics' is missing (present: {sorted(attrs)}); re-run the ingest stage")
    try:
        k = np.asarray(attrs["intrinsics"], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"attribute 'intrinsics' is not a 3x3 list of numbers: {attrs['intrinsics']!r}") from err
    if k.shape != (3, 3) or not np.all(np.isfinite(k)):
        raise ValueError(f"attribute 'intrinsics' must be a finite 3x3 matrix, got shape {k.shape}: {k.tolist()}")
    if k[0, 0] <= 0 or k[1, 1] <= 0 or k[0, 1] != 0 or k[1, 0] != 0 or np.any(k[2] != [0.0, 0.0, 1.0]):
        raise ValueError(
            f"attribute 'intrinsics' must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {k.tolist()}"
        )
    return k


def intrinsics_to_attrs(intrinsics: np.ndarray) -> dict:
    """The attributes :func:`intrinsics_from_attrs` reads back: ``{"intrinsics": K as a 3x3 list}``
    (checked the same way, so an artifact is never written with a K it could not be read with)."""
    attrs = {"intrinsics": np.asarray(intrinsics, dtype=np.float64).tolist()}
    intrinsics_from_attrs(attrs)
    return attrs


def backproject(depth: np.ndarray, intrinsics: np.ndarray) -> np.ndarray:
    """Depth ``[H, W]`` (metres, z) to camera-frame points ``[H, W, 3]``."""
    assert depth.ndim == 2, f"depth is [H, W], got shape {depth.shape}"
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - intrinsics[0, 2]) / intrinsics[0, 0] * depth
    y = (v - intrinsics[1, 2]) / intrinsics[1, 1] * depth
    return np.stack([x, y, depth], axis=-1)


def project(points_cam: np.ndarray, intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points ``[..., 3]`` to pixels ``[..., 2]`` (u, v) and depth ``[...]``."""
    assert points_cam.shape[-1] == 3, f"points are [..., 3], got shape {points_cam.shape}"
    z = points_cam[..., 2]
    safe_z = np.where(np.abs(z) < 1e-12, 1e-12, z)
    u = intrinsics[0, 0] * points_cam[..., 0] / safe_z + intrinsics[0, 2]
    v = intrinsics[1, 1] * points_cam[..., 1] / safe_z + intrinsics[1, 2]
    return np.stack([u, v], axis=-1), z


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to points ``[..., 3]``."""
    assert pose.shape == (4, 4), f"pose is 4x4, got shape {pose.shape}"
    return points @ pose[:3, :3].T + pose[:3, 3]


def umeyama_alignment(
    source: np.ndarray,  # [N, 3] float64
    target: np.ndarray,  # [N, 3] float64
    with_scale: bool,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``(R [3, 3], t [3], s)`` minimising ``sum ||target - (s R source + t)||^2``.

    Umeyama (1991), including the sign correction that keeps ``R`` a proper rotation when the
    best orthogonal fit would be a reflection. ``s`` is 1.0 when ``with_scale`` is False.
    """
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    assert src.ndim == 2 and src.shape[1] == 3, f"source is [N, 3], got shape {src.shape}"
    assert dst.shape == src.shape, f"target must match source {src.shape}, got shape {dst.shape}"
    n = src.shape[0]
    if n < 3:
        raise ValueError(f"umeyama_alignment needs at least 3 point pairs, got {n}")
    mean_src = src.mean(axis=0)
    mean_dst = dst.mean(axis=0)
    centred_src = src - mean_src
    centred_dst = dst - mean_dst
    var_src = float(np.mean(np.sum(centred_src**2, axis=1)))
    # Relative test: absolute thresholds would depend on the units of the points.
    if var_src <= (1e-12 * max(1.0, float(np.abs(mean_src).max()))) ** 2:
        raise ValueError("umeyama_alignment: all source points are identical; no alignment is defined")
    covariance = centred_dst.T @ centred_src / n
    u, d, vt = np.linalg.svd(covariance)
    # With fewer than two non-zero singular values (collinear points) the rotation is undetermined.
    if d[1] <= 1e-12 * d[0]:
        raise ValueError("umeyama_alignment: points are collinear (degenerate covariance); rotation is undetermined")
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    rotation = (u * sign) @ vt
    scale = float(np.sum(d * sign) / var_src) if with_scale else 1.0
    translation = mean_dst - scale * rotation @ mean_src
    return rotation, translation, scale
