"""Masked dense bundle adjustment: keyframe poses and per-pixel inverse depths on a grid.

The unknowns are camera-to-world poses ``T_k`` (``ggd_flow.geometry``'s convention), updated on the
right, ``T_k <- T_k exp(xi_k)`` with ``xi = (rho, phi)``, and one inverse depth ``d`` per grid pixel of
each keyframe. For an edge (i -> j) a grid pixel p of keyframe i with inverse depth d is the
homogeneous point ``(x, y, 1, d)`` (x, y its normalised ray); its image in keyframe j is
``pi(T_j^-1 T_i (x, y, 1, d))``. The cost (the paper's masked DBA, eq. for tracking) is

    sum_edges sum_p  w_ij(p) rho_huber(|pi(...) - target_ij(p)|)              reprojection
  + lambda_d sum_k sum_p  S_k(p) (d_k(p) - 1 / D_est,k(p))^2                 mono-depth prior
  + lambda_s sum_k ||log(T_{k-1}^-1 T_k)||^2                                 smoothness

with ``w = confidence * S`` and ``S = 1 - M`` the static weight (dynamic pixels contribute nothing).
Each Gauss-Newton step eliminates the depths (their block is diagonal) with the Schur complement,
solves the reduced pose system with Levenberg-Marquardt damping ``diag += ep + lm * diag``, and
back-substitutes the depths. Vectorised torch; any device.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ggd_flow.geometry_torch import backproject, invert_se3, se3_exp, se3_log, skew


EDGE_CHUNK = 128
"""Edges linearised at once in a Gauss-Newton step: bounds the Jacobians to about 30 MB at 1200 pixels per edge."""


@dataclass
class Graph:
    """The factors of one optimisation: directed edges i -> j with their correspondences."""

    source: Tensor  # [E] long, keyframe index i (into the poses / inverse depths tensors)
    target_frame: Tensor  # [E] long, keyframe index j
    target: Tensor  # [E, P, 2] pixel in keyframe j where grid pixel p of keyframe i is seen
    weight: Tensor  # [E, P] confidence x static weight, >= 0

    def __post_init__(self):
        edges = self.source.shape[0]
        assert self.target_frame.shape == (edges,), f"target_frame is {tuple(self.target_frame.shape)}, expected ({edges},)"
        assert self.target.ndim == 3 and self.target.shape[0] == edges and self.target.shape[2] == 2, (
            f"target is {tuple(self.target.shape)}, expected [{edges}, P, 2]"
        )
        assert self.weight.shape == self.target.shape[:2], f"weight is {tuple(self.weight.shape)}, expected {tuple(self.target.shape[:2])}"


@dataclass
class DepthPrior:
    """lambda_d S (d - d_prior)^2 per grid pixel; keyframes without a prior have weight 0."""

    inverse_depth: Tensor  # [K, P] 1 / D_est, any value where weight is 0
    weight: Tensor  # [K, P] lambda_d * S (0: no prior)


@dataclass(frozen=True)
class Damping:
    """Levenberg-Marquardt damping of the reduced pose system: diag += epsilon + lm * diag."""

    lm: float = 1e-4
    epsilon: float = 0.1
    depth: float = 1e-6
    """Added to the depth block, so pixels nobody observes keep their value."""


def normalised_rays(pixels: Tensor, intrinsics: Tensor) -> Tensor:
    """``pixels [P, 2]`` (u, v), ``intrinsics [4]`` (fx, fy, cx, cy) -> rays ``[P, 3]`` (x, y, 1)."""
    assert pixels.ndim == 2 and pixels.shape[1] == 2, f"pixels are [P, 2], got {tuple(pixels.shape)}"
    assert intrinsics.shape == (4,), f"intrinsics are (fx, fy, cx, cy), got {tuple(intrinsics.shape)}"
    # The point at unit depth is the ray (x, y, 1).
    return backproject(pixels, torch.ones_like(pixels[:, 0]), intrinsics)


def huber_weight(norm: Tensor, threshold: float) -> Tensor:
    """IRLS weight of the Huber loss on residual norms ``[...]``: 1 inside, threshold / |r| outside."""
    return torch.where(norm <= threshold, torch.ones_like(norm), threshold / norm.clamp_min(1e-12))


def huber_cost(norm: Tensor, threshold: float) -> Tensor:
    """Huber loss ``[...]`` of residual norms: |r|^2 / 2 inside, threshold (|r| - threshold / 2) outside."""
    return torch.where(norm <= threshold, 0.5 * norm**2, threshold * (norm - 0.5 * threshold))


@dataclass
class Linearisation:
    """Residuals and Jacobians of every edge at the current estimate."""

    residual: Tensor  # [E, P, 2] projected - target, pixels
    valid: Tensor  # [E, P] bool, point in front of both cameras
    jac_source: Tensor | None  # [E, P, 2, 6] d residual / d xi_i
    jac_target: Tensor | None  # [E, P, 2, 6] d residual / d xi_j
    jac_depth: Tensor | None  # [E, P, 2] d residual / d d_i


def reproject(
    poses: Tensor, inverse_depth: Tensor, rays: Tensor, intrinsics: Tensor, graph: Graph, min_depth: float, jacobians: bool = True
) -> Linearisation:
    """Project every edge's grid pixels from keyframe i into keyframe j, with the Jacobians (unless not asked for).

    poses: [K, 4, 4] camera-to-world; inverse_depth: [K, P]; rays: [P, 3] (x, y, 1).
    """
    assert poses.ndim == 3 and poses.shape[1:] == (4, 4), f"poses are [K, 4, 4], got {tuple(poses.shape)}"
    assert inverse_depth.shape == (poses.shape[0], rays.shape[0]), (
        f"inverse_depth is {tuple(inverse_depth.shape)}, expected [{poses.shape[0]}, {rays.shape[0]}]"
    )
    fx, fy = intrinsics[0], intrinsics[1]
    relative = invert_se3(poses[graph.target_frame]) @ poses[graph.source]  # [E, 4, 4] camera i -> camera j
    rotation, translation = relative[:, :3, :3], relative[:, :3, 3]
    depth_i = inverse_depth[graph.source]  # [E, P]
    # The point scaled by its inverse depth: (x, y, 1, d) maps to (R (x, y, 1) + t d, d); projection ignores the scale.
    point = torch.einsum("eab,pb->epa", rotation, rays) + translation[:, None, :] * depth_i[..., None]  # [E, P, 3]
    x, y, z = point.unbind(-1)
    # z / d is the metric depth in camera j; the ray's depth in camera i is 1 / d.
    valid = (z > min_depth * depth_i) & (depth_i > 0)
    inverse_z = 1.0 / torch.where(valid, z, torch.ones_like(z))
    u, v = x * inverse_z, y * inverse_z
    residual = torch.stack([fx * u + intrinsics[2], fy * v + intrinsics[3]], dim=-1) - graph.target
    if not jacobians:
        return Linearisation(residual, valid, None, None, None)

    zeros = torch.zeros_like(inverse_z)
    jac_project = torch.stack(
        [torch.stack([fx * inverse_z, zeros, -fx * u * inverse_z], -1), torch.stack([zeros, fy * inverse_z, -fy * v * inverse_z], -1)], -2
    )  # [E, P, 2, 3]
    # T_i exp(xi_i): d point / d rho_i = d R, d point / d phi_i = -R [ray]x; a row a of A = J_pi R gives
    # -a^T [ray]x = (ray x a)^T. exp(-xi_j) T_j^-1: d point / d rho_j = -d I, d point / d phi_j = [point]x,
    # whose rows are (a x point)^T.
    project_rotated = jac_project @ rotation[:, None]  # [E, P, 2, 3]
    jac_source = torch.cat(
        [project_rotated * depth_i[..., None, None], torch.linalg.cross(rays[None, :, None, :].expand_as(project_rotated), project_rotated)], -1
    )
    jac_target = torch.cat(
        [-jac_project * depth_i[..., None, None], torch.linalg.cross(jac_project, point[:, :, None, :].expand_as(jac_project))], -1
    )
    return Linearisation(
        residual=residual,
        valid=valid,
        jac_source=jac_source,
        jac_target=jac_target,
        jac_depth=torch.einsum("epab,eb->epa", jac_project, translation),
    )


def robust_weights(lin: Linearisation, graph: Graph, huber: float) -> Tensor:
    """Total weight ``[E, P]``: confidence x static weight x Huber IRLS weight, 0 where the point is invalid."""
    norm = lin.residual.norm(dim=-1)
    return torch.where(lin.valid, graph.weight * huber_weight(norm, huber), torch.zeros_like(norm))


def adjoint_se3(pose: Tensor) -> Tensor:
    """Adjoint ``[..., 6, 6]`` of poses ``[..., 4, 4]`` for xi = (rho, phi): [[R, [t]x R], [0, R]]."""
    rotation, translation = pose[..., :3, :3], pose[..., :3, 3]
    top = torch.cat([rotation, skew(translation) @ rotation], dim=-1)
    bottom = torch.cat([torch.zeros_like(rotation), rotation], dim=-1)
    return torch.cat([top, bottom], dim=-2)


def smoothness_terms(poses: Tensor, pairs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Residuals ``[S, 6]`` = log(T_a^-1 T_b) of consecutive keyframe pairs ``[S, 2]`` (a, b) and their
    Jacobians w.r.t. xi_a and xi_b ``[S, 6, 6]`` (first order: J_r^-1 ~ I)."""
    first, second = poses[pairs[:, 0]], poses[pairs[:, 1]]
    relative = invert_se3(first) @ second
    residual = se3_log(relative)
    eye = torch.eye(6, dtype=poses.dtype, device=poses.device).expand(len(pairs), 6, 6)
    return residual, -adjoint_se3(invert_se3(relative)), eye


def total_cost(
    poses: Tensor, inverse_depth: Tensor, rays: Tensor, intrinsics: Tensor, graph: Graph, huber: float, min_depth: float,
    prior: DepthPrior | None = None, smooth_pairs: Tensor | None = None, lambda_smooth: float = 0.0,
) -> float:
    """The cost of the module docstring at the given estimate."""
    lin = reproject(poses, inverse_depth, rays, intrinsics, graph, min_depth, jacobians=False)
    norm = lin.residual.norm(dim=-1)
    cost = torch.where(lin.valid, graph.weight * huber_cost(norm, huber), torch.zeros_like(norm)).sum()
    if prior is not None:
        cost = cost + 0.5 * (prior.weight * (inverse_depth - prior.inverse_depth) ** 2).sum()
    if smooth_pairs is not None and len(smooth_pairs) and lambda_smooth > 0:
        residual, _, _ = smoothness_terms(poses, smooth_pairs)
        cost = cost + 0.5 * lambda_smooth * (residual**2).sum()
    return float(cost)


@dataclass
class StepResult:
    pose_update: Tensor  # [K, 6] (zeros for fixed poses)
    depth_update: Tensor  # [K, P]
    depth_information: Tensor  # [K, P] diagonal of the depth block (sum of weights x |d r / d d|^2)
    active_edges: int


def gauss_newton_step(
    poses: Tensor,  # [K, 4, 4]
    inverse_depth: Tensor,  # [K, P]
    rays: Tensor,  # [P, 3]
    intrinsics: Tensor,  # [4]
    graph: Graph,
    fixed: Tensor,  # [K] bool, poses held constant
    huber: float,
    min_depth: float,
    damping: Damping,
    prior: DepthPrior | None = None,
    smooth_pairs: Tensor | None = None,  # [S, 2] long
    lambda_smooth: float = 0.0,
) -> StepResult:
    """One damped Gauss-Newton step on the cost of the module docstring, depths eliminated by Schur."""
    count, pixels = inverse_depth.shape
    assert fixed.shape == (count,), f"fixed is {tuple(fixed.shape)}, expected ({count},)"
    dtype, device = poses.dtype, poses.device
    src, dst = graph.source, graph.target_frame
    edges = src.shape[0]
    # Coupling blocks are kept per (pose, depth keyframe) pair: the edge's own source, and its target.
    pair_keys, pair_index = torch.unique(torch.cat([src * count + src, dst * count + src]), return_inverse=True)
    hessian = torch.zeros(count, count, 6, 6, dtype=dtype, device=device)
    gradient = torch.zeros(count, 6, dtype=dtype, device=device)
    information = torch.zeros(count, pixels, dtype=dtype, device=device)
    depth_gradient = torch.zeros(count, pixels, dtype=dtype, device=device)
    coupling = torch.zeros(len(pair_keys), pixels, 6, dtype=dtype, device=device)
    active = 0
    # Edges are linearised in chunks, so the Jacobians' memory is bounded whatever the graph's size.
    for first in range(0, edges, EDGE_CHUNK):
        chunk = slice(first, min(first + EDGE_CHUNK, edges))
        sub = Graph(src[chunk], dst[chunk], graph.target[chunk], graph.weight[chunk])
        lin = reproject(poses, inverse_depth, rays, intrinsics, sub, min_depth)
        weight = robust_weights(lin, sub, huber)  # [e, P]
        active += int(((weight > 0).sum(1) > 0).sum())
        size = weight.shape[0]
        # Rows are (pixel, coordinate) pairs: batched [e, 2P, 6] products are far faster than einsum here.
        jac_src = lin.jac_source.reshape(size, 2 * pixels, 6)
        jac_dst = lin.jac_target.reshape(size, 2 * pixels, 6)
        row_weight = weight.repeat_interleave(2, dim=1)[..., None]  # [e, 2P, 1]
        weighted_src = (jac_src * row_weight).transpose(1, 2)  # [e, 6, 2P]
        weighted_dst = (jac_dst * row_weight).transpose(1, 2)
        residual_rows = lin.residual.reshape(size, 2 * pixels, 1)
        h_sd = weighted_src @ jac_dst
        hessian.index_put_((sub.source, sub.source), weighted_src @ jac_src, accumulate=True)
        hessian.index_put_((sub.source, sub.target_frame), h_sd, accumulate=True)
        hessian.index_put_((sub.target_frame, sub.source), h_sd.transpose(1, 2), accumulate=True)
        hessian.index_put_((sub.target_frame, sub.target_frame), weighted_dst @ jac_dst, accumulate=True)
        gradient.index_add_(0, sub.source, (weighted_src @ residual_rows)[..., 0])
        gradient.index_add_(0, sub.target_frame, (weighted_dst @ residual_rows)[..., 0])
        # Depth block (diagonal) and the pose-depth coupling.
        information.index_add_(0, sub.source, weight * (lin.jac_depth**2).sum(-1))
        depth_gradient.index_add_(0, sub.source, weight * (lin.jac_depth * lin.residual).sum(-1))
        weighted_depth = lin.jac_depth * weight[..., None]  # [e, P, 2]
        coupling.index_add_(0, pair_index[chunk], (lin.jac_source * weighted_depth[..., None]).sum(2))
        coupling.index_add_(0, pair_index[edges + first: edges + chunk.stop], (lin.jac_target * weighted_depth[..., None]).sum(2))
    if smooth_pairs is not None and len(smooth_pairs) and lambda_smooth > 0:
        residual, jac_a, jac_b = smoothness_terms(poses, smooth_pairs)
        a, b = smooth_pairs[:, 0], smooth_pairs[:, 1]
        for (row, jac_row) in ((a, jac_a), (b, jac_b)):
            gradient.index_add_(0, row, lambda_smooth * torch.einsum("ski,sk->si", jac_row, residual))
            for (col, jac_col) in ((a, jac_a), (b, jac_b)):
                hessian.index_put_((row, col), lambda_smooth * jac_row.transpose(1, 2) @ jac_col, accumulate=True)
    if prior is not None:
        information = information + prior.weight
        depth_gradient = depth_gradient + prior.weight * (inverse_depth - prior.inverse_depth)
    depth_hessian = information + damping.depth
    pair_pose, pair_frame = pair_keys // count, pair_keys % count

    # Schur complement: reduced = H - E C^-1 E^T, rhs = g - E C^-1 v, keyframe by keyframe.
    inverse_c = 1.0 / depth_hessian  # [K, P]
    reduced = hessian.clone()
    reduced_gradient = gradient.clone()
    scaled = coupling * inverse_c[pair_frame][..., None]  # [pairs, P, 6]
    reduced_gradient.index_add_(0, pair_pose, -torch.einsum("npi,np->ni", scaled, depth_gradient[pair_frame]))
    for frame in torch.unique(pair_frame).tolist():
        members = torch.nonzero(pair_frame == frame).squeeze(1)
        block = torch.einsum("apc,bpd->abcd", scaled[members], coupling[members])  # [m, m, 6, 6]
        poses_of = pair_pose[members]
        rows = poses_of[:, None].expand(-1, len(members))
        cols = poses_of[None, :].expand(len(members), -1)
        reduced.index_put_((rows.reshape(-1), cols.reshape(-1)), -block.reshape(-1, 6, 6), accumulate=True)

    free = torch.nonzero(~fixed).squeeze(1)
    pose_update = torch.zeros(count, 6, dtype=dtype, device=device)
    if len(free):
        system = reduced[free][:, free].permute(0, 2, 1, 3).reshape(6 * len(free), 6 * len(free))
        diagonal = torch.diagonal(system)
        system = system + torch.diag(damping.epsilon + damping.lm * diagonal)
        rhs = -reduced_gradient[free].reshape(-1)
        solution = _solve_symmetric(system, rhs)
        pose_update[free] = solution.reshape(-1, 6)
    # Back-substitution: C dd = -(v + E^T dxi).
    back = torch.zeros(count, pixels, dtype=dtype, device=device)
    back.index_add_(0, pair_frame, torch.einsum("npi,ni->np", coupling, pose_update[pair_pose]))
    depth_update = -(depth_gradient + back) * inverse_c
    return StepResult(pose_update, depth_update, information, active)


def _solve_symmetric(system: Tensor, rhs: Tensor) -> Tensor:
    """Cholesky solve of a damped normal system; least squares if it is not positive definite."""
    factor, info = torch.linalg.cholesky_ex(system)
    if int(info) == 0:
        return torch.cholesky_solve(rhs[:, None], factor)[:, 0]
    return torch.linalg.lstsq(system, rhs[:, None]).solution[:, 0]


def apply_update(poses: Tensor, inverse_depth: Tensor, step: StepResult, min_inverse_depth: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Right-multiplied pose update and additive, clamped inverse-depth update."""
    new_poses = poses @ se3_exp(step.pose_update)
    new_depth = (inverse_depth + step.depth_update).clamp_min(min_inverse_depth)
    return new_poses, new_depth


def normalise_scale(poses: Tensor, inverse_depth: Tensor, anchor: int, observed: Tensor) -> tuple[Tensor, Tensor]:
    """Fix the monocular scale gauge: scale the world about keyframe ``anchor``'s centre so that the mean
    observed inverse depth is 1. Neither the reprojection cost nor its minimiser changes.

    observed: [K, P] bool, the inverse depths that count for the mean.
    """
    if not bool(observed.any()):
        return poses, inverse_depth
    factor = inverse_depth[observed].mean()
    out = poses.clone()
    centre = poses[anchor, :3, 3]
    out[:, :3, 3] = centre + (poses[:, :3, 3] - centre) * factor
    return out, inverse_depth / factor


def motion_only_step(
    pose: Tensor,  # [4, 4] camera-to-world of the frame being refined
    keyframe_poses: Tensor,  # [M, 4, 4]
    keyframe_inverse_depth: Tensor,  # [M, P]
    rays: Tensor,  # [P, 3]
    intrinsics: Tensor,  # [4]
    target: Tensor,  # [M, P, 2] where each keyframe grid pixel is seen in the frame
    weight: Tensor,  # [M, P]
    huber: float,
    min_depth: float,
    damping: float = 1e-4,
) -> tuple[Tensor, float]:
    """One damped Gauss-Newton step for a single pose against fixed keyframes; returns (pose, weight sum)."""
    count = keyframe_poses.shape[0]
    poses = torch.cat([keyframe_poses, pose[None]])
    graph = Graph(
        source=torch.arange(count, device=pose.device),
        target_frame=torch.full((count,), count, dtype=torch.long, device=pose.device),
        target=target,
        weight=weight,
    )
    depth = torch.cat([keyframe_inverse_depth, torch.ones_like(keyframe_inverse_depth[:1])])
    lin = reproject(poses, depth, rays, intrinsics, graph, min_depth)
    total = robust_weights(lin, graph, huber)
    jac = lin.jac_target * total[..., None, None]
    hessian = torch.einsum("epki,epkj->ij", jac, lin.jac_target)
    gradient = torch.einsum("epki,epk->i", jac, lin.residual)
    hessian = hessian + torch.diag(damping + damping * torch.diagonal(hessian))
    update = _solve_symmetric(hessian, -gradient)
    return pose @ se3_exp(update), float(total.sum())
