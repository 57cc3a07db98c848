"""The tracking solver (ggd_flow.tracking.bundle_adjustment) and its correspondences
(ggd_flow.tracking.correspondence), on small synthetic scenes with exact answers.

Jacobians are checked against autograd of the residual under the solver's own parametrisation
(right-multiplied pose updates ``T @ exp(xi)``, additive inverse depths); the Schur-complement step
against a dense solve of the full normal equations; Gauss-Newton against the truth it must recover.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from ggd_flow.geometry_torch import invert_se3, se3_exp, se3_log
from ggd_flow.tracking.bundle_adjustment import (
    Damping,
    DepthPrior,
    Graph,
    StepResult,
    adjoint_se3,
    apply_update,
    gauss_newton_step,
    huber_cost,
    huber_weight,
    motion_only_step,
    normalise_scale,
    normalised_rays,
    reproject,
    robust_weights,
    smoothness_terms,
    total_cost,
)
from ggd_flow.tracking.correspondence import (
    Correspondences,
    DisCorrespondences,
    consistent_correspondences,
    grid_pixels,
    pool_to_cells,
    sample_bilinear,
)

F64 = torch.float64
HW = (24, 32)  # image of the synthetic scenes
STRIDE = 4  # -> a 6 x 8 grid, P = 48
INTRINSICS = torch.tensor([30.0, 31.0, 15.5, 11.5], dtype=F64)  # fx, fy, cx, cy
MIN_DEPTH = 0.05


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# -- synthetic scenes -----------------------------------------------------------------------------
def random_poses(count: int, seed: int, spread: float = 0.25, dtype=F64) -> torch.Tensor:  # [K, 4, 4]
    """Keyframe 0 at the origin, the others a few decimetres and degrees away (camera-to-world)."""
    gen = torch.Generator().manual_seed(seed)
    xi = torch.randn(count, 6, generator=gen, dtype=F64) * torch.tensor([spread] * 3 + [0.05] * 3, dtype=F64)
    xi[0] = 0.0
    return se3_exp(xi).to(dtype)


def random_inverse_depth(count: int, points: int, seed: int, dtype=F64) -> torch.Tensor:  # [K, P], depths 1.25-4 m
    gen = torch.Generator().manual_seed(seed + 1000)
    return (0.25 + 0.55 * torch.rand(count, points, generator=gen, dtype=F64)).to(dtype)


def scene_rays(dtype=F64) -> torch.Tensor:  # [P, 3]
    pixels = torch.as_tensor(grid_pixels(HW, STRIDE).reshape(-1, 2), dtype=dtype)
    return normalised_rays(pixels, INTRINSICS.to(dtype))


def all_pairs(count: int) -> tuple[torch.Tensor, torch.Tensor]:
    pairs = [(i, j) for i in range(count) for j in range(count) if i != j]
    return torch.tensor([i for i, _ in pairs]), torch.tensor([j for _, j in pairs])


def exact_graph(poses, inverse_depth, rays, weight_seed: int | None = None) -> Graph:
    """All ordered keyframe pairs, targets projected from the true poses and depths (zero residual)."""
    source, target_frame = all_pairs(poses.shape[0])
    points = rays.shape[0]
    probe = Graph(source, target_frame, torch.zeros(len(source), points, 2, dtype=poses.dtype),
                  torch.ones(len(source), points, dtype=poses.dtype))
    lin = reproject(poses, inverse_depth, rays, INTRINSICS.to(poses.dtype), probe, MIN_DEPTH)
    assert bool(lin.valid.all()), "the synthetic scene must be in front of every camera"
    weight = torch.ones(len(source), points, dtype=poses.dtype)
    if weight_seed is not None:
        weight = 0.2 + torch.rand(len(source), points, generator=torch.Generator().manual_seed(weight_seed), dtype=F64).to(poses.dtype)
    return Graph(source, target_frame, lin.residual.clone(), weight)


def perturb(poses, inverse_depth, seed: int, pose_scale=0.02, depth_scale=0.1, keep: int = 1):
    """Poses moved by ~``pose_scale`` (all but the first ``keep``), inverse depths scaled by ~1 +- depth_scale."""
    gen = torch.Generator().manual_seed(seed + 7)
    xi = pose_scale * torch.randn(poses.shape[0], 6, generator=gen, dtype=F64)
    xi[:keep] = 0.0
    factor = 1.0 + depth_scale * torch.randn(inverse_depth.shape, generator=gen, dtype=F64)
    return poses @ se3_exp(xi), inverse_depth * factor.clamp(0.7, 1.3)


# -- reproject and its Jacobians ------------------------------------------------------------------
def test_reproject_smoke_shapes_and_zero_residual_at_truth():
    poses, depth, rays = random_poses(3, 0), random_inverse_depth(3, 48, 0), scene_rays()
    graph = exact_graph(poses, depth, rays)
    lin = reproject(poses, depth, rays, INTRINSICS, graph, MIN_DEPTH)
    edges = len(graph.source)
    assert lin.residual.shape == (edges, 48, 2) and lin.valid.shape == (edges, 48) and lin.valid.dtype == torch.bool
    assert lin.jac_source.shape == (edges, 48, 2, 6) and lin.jac_target.shape == (edges, 48, 2, 6)
    assert lin.jac_depth.shape == (edges, 48, 2)
    assert float(lin.residual.abs().max()) < 1e-10


def test_reproject_identity_edge_maps_each_pixel_onto_itself():
    """An edge from a keyframe to a copy of itself projects every grid pixel back onto it, at any depth."""
    pose = random_poses(2, 3)[1:]
    poses = torch.cat([pose, pose])
    rays = scene_rays()
    depth = random_inverse_depth(2, 48, 3)
    graph = Graph(torch.tensor([0]), torch.tensor([1]), torch.zeros(1, 48, 2, dtype=F64), torch.ones(1, 48, dtype=F64))
    lin = reproject(poses, depth, rays, INTRINSICS, graph, MIN_DEPTH)
    pixels = torch.as_tensor(grid_pixels(HW, STRIDE).reshape(-1, 2), dtype=F64)
    torch.testing.assert_close(lin.residual[0], pixels, atol=1e-10, rtol=0)
    assert float(lin.jac_depth.abs().max()) < 1e-10  # no baseline: depth is unobservable


def test_reproject_projection_matches_a_direct_computation():
    """pi(K T_j^-1 T_i X) with X the metric point of each grid pixel (depth 1 / d along its ray)."""
    poses, depth, rays = random_poses(3, 4), random_inverse_depth(3, 48, 4), scene_rays()
    source, target_frame = all_pairs(3)
    graph = Graph(source, target_frame, torch.zeros(6, 48, 2, dtype=F64), torch.ones(6, 48, dtype=F64))
    lin = reproject(poses, depth, rays, INTRINSICS, graph, MIN_DEPTH)
    fx, fy, cx, cy = INTRINSICS.tolist()
    for e, (i, j) in enumerate(zip(source.tolist(), target_frame.tolist())):
        points_i = rays / depth[i][:, None]  # metric camera-i points
        world = points_i @ poses[i, :3, :3].T + poses[i, :3, 3]
        cam_j = (world - poses[j, :3, 3]) @ poses[j, :3, :3]  # R_j^T (X - t_j)
        expected = torch.stack([fx * cam_j[:, 0] / cam_j[:, 2] + cx, fy * cam_j[:, 1] / cam_j[:, 2] + cy], -1)
        torch.testing.assert_close(lin.residual[e], expected, atol=1e-10, rtol=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reproject_jacobians_match_autograd(seed):
    """jac_source / jac_target / jac_depth = d residual / d (xi_i, xi_j, d_i) for T <- T exp(xi), float64."""
    count = 3
    poses, rays = random_poses(count, seed), scene_rays()
    depth = random_inverse_depth(count, 48, seed)
    graph = exact_graph(poses, depth, rays)
    poses, depth = perturb(poses, depth, seed, pose_scale=0.05)  # away from the zero-residual point
    lin = reproject(poses, depth, rays, INTRINSICS, graph, MIN_DEPTH)
    assert bool(lin.valid.all())

    def residual(xi, inverse_depth):  # [K, 6], [K, P] -> [E, P, 2]
        return reproject(poses @ se3_exp(xi), inverse_depth, rays, INTRINSICS, graph, MIN_DEPTH).residual

    jac_xi, jac_d = torch.autograd.functional.jacobian(residual, (torch.zeros(count, 6, dtype=F64), depth))
    # jac_xi: [E, P, 2, K, 6]; jac_d: [E, P, 2, K, P]
    for e, (i, j) in enumerate(zip(graph.source.tolist(), graph.target_frame.tolist())):
        torch.testing.assert_close(lin.jac_source[e], jac_xi[e, :, :, i], atol=1e-9, rtol=1e-7)
        torch.testing.assert_close(lin.jac_target[e], jac_xi[e, :, :, j], atol=1e-9, rtol=1e-7)
        others = [k for k in range(count) if k not in (i, j)]
        assert float(jac_xi[e, :, :, others].abs().max()) == 0.0
        diagonal = jac_d[e, :, :, i].diagonal(dim1=0, dim2=2).T  # [P, 2]: d r_p / d d_i(p)
        torch.testing.assert_close(lin.jac_depth[e], diagonal, atol=1e-9, rtol=1e-7)
        # A residual depends on its own pixel's depth only.
        off = jac_d[e].clone()
        off[:, :, i] -= torch.diag_embed(diagonal.T).permute(1, 0, 2)
        assert float(off.abs().max()) < 1e-12


def test_reproject_flags_points_behind_the_target_camera_and_nonpositive_depths():
    rays = scene_rays()
    behind = torch.eye(4, dtype=F64)
    behind[:3, :3] = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=F64))  # turned around
    behind[2, 3] = -0.5
    poses = torch.stack([torch.eye(4, dtype=F64), behind])
    depth = torch.full((2, 48), 0.5, dtype=F64)
    depth[0, :5] = 0.0
    graph = Graph(torch.tensor([0]), torch.tensor([1]), torch.zeros(1, 48, 2, dtype=F64), torch.ones(1, 48, dtype=F64))
    lin = reproject(poses, depth, rays, INTRINSICS, graph, MIN_DEPTH)
    assert not bool(lin.valid.any())
    for tensor in (lin.residual, lin.jac_source, lin.jac_target, lin.jac_depth):
        assert bool(torch.isfinite(tensor).all())
    assert float(robust_weights(lin, graph, 1.0).abs().max()) == 0.0


def test_reproject_rejects_wrong_shapes():
    poses, depth, rays = random_poses(2, 0), random_inverse_depth(2, 48, 0), scene_rays()
    graph = exact_graph(poses, depth, rays)
    with pytest.raises(AssertionError, match="poses"):
        reproject(poses[:, :3], depth, rays, INTRINSICS, graph, MIN_DEPTH)
    with pytest.raises(AssertionError, match="inverse_depth"):
        reproject(poses, depth[:, :40], rays, INTRINSICS, graph, MIN_DEPTH)
    with pytest.raises(AssertionError, match="pixels"):
        normalised_rays(torch.zeros(5, 3, dtype=F64), INTRINSICS)
    with pytest.raises(AssertionError, match="intrinsics"):
        normalised_rays(torch.zeros(5, 2, dtype=F64), torch.eye(3, dtype=F64))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_reproject_and_step_keep_dtype(dtype):
    poses, depth, rays = random_poses(3, 5, dtype=dtype), random_inverse_depth(3, 48, 5, dtype=dtype), scene_rays(dtype)
    graph = exact_graph(poses, depth, rays)
    start_poses, start_depth = perturb(poses.double(), depth.double(), 5)
    start_poses, start_depth = start_poses.to(dtype), start_depth.to(dtype)
    lin = reproject(start_poses, start_depth, rays, INTRINSICS.to(dtype), graph, MIN_DEPTH)
    for tensor in (lin.residual, lin.jac_source, lin.jac_target, lin.jac_depth):
        assert tensor.dtype == dtype
    step = gauss_newton_step(start_poses, start_depth, rays, INTRINSICS.to(dtype), graph, torch.tensor([True, False, False]),
                             huber=5.0, min_depth=MIN_DEPTH, damping=Damping())
    assert step.pose_update.dtype == dtype and step.depth_update.dtype == dtype and step.depth_information.dtype == dtype
    assert step.pose_update.shape == (3, 6) and step.depth_update.shape == (3, 48) and step.active_edges == 6
    assert float(step.pose_update[0].abs().max()) == 0.0  # the fixed pose
    # float32 agrees with the float64 reference.
    ref = reproject(start_poses.double(), start_depth.double(), rays.double(), INTRINSICS, graph_as(graph, F64), MIN_DEPTH)
    tol = 1e-9 if dtype == F64 else 2e-3
    torch.testing.assert_close(lin.residual.double(), ref.residual, atol=tol, rtol=tol)


def graph_as(graph: Graph, dtype) -> Graph:
    return Graph(graph.source, graph.target_frame, graph.target.to(dtype), graph.weight.to(dtype))


# -- robust cost ----------------------------------------------------------------------------------
def test_huber_weight_and_cost_values():
    norm = torch.tensor([0.0, 0.5, 1.0, 2.0, 4.0], dtype=F64)
    torch.testing.assert_close(huber_weight(norm, 1.0), torch.tensor([1.0, 1.0, 1.0, 0.5, 0.25], dtype=F64))
    torch.testing.assert_close(huber_cost(norm, 1.0), torch.tensor([0.0, 0.125, 0.5, 1.5, 3.5], dtype=F64))
    torch.testing.assert_close(huber_cost(norm, 2.0), torch.tensor([0.0, 0.125, 0.5, 2.0, 6.0], dtype=F64))


def test_huber_weight_is_the_irls_weight_of_the_cost():
    """d cost / d |r| = w(|r|) |r|, continuous across the threshold (the cost is C1)."""
    norm = torch.tensor([1e-3, 0.3, 1.49, 1.51, 3.0, 50.0], dtype=F64, requires_grad=True)
    (grad,) = torch.autograd.grad(huber_cost(norm, 1.5).sum(), norm)
    torch.testing.assert_close(grad, huber_weight(norm.detach(), 1.5) * norm.detach())
    below, above = huber_cost(torch.tensor([1.5 - 1e-9, 1.5 + 1e-9], dtype=F64), 1.5)
    assert abs(float(above - below)) < 1e-8


def test_total_cost_counts_weighted_huber_prior_and_smoothness():
    poses, depth, rays = random_poses(3, 6), random_inverse_depth(3, 48, 6), scene_rays()
    graph = exact_graph(poses, depth, rays, weight_seed=6)
    assert total_cost(poses, depth, rays, INTRINSICS, graph, 1.0, MIN_DEPTH) < 1e-18
    moved_poses, moved_depth = perturb(poses, depth, 6)
    lin = reproject(moved_poses, moved_depth, rays, INTRINSICS, graph, MIN_DEPTH)
    expected = (graph.weight * huber_cost(lin.residual.norm(dim=-1), 1.0)).sum()
    prior = DepthPrior(depth, torch.full_like(depth, 0.3))
    expected = expected + 0.5 * 0.3 * ((moved_depth - depth) ** 2).sum()
    pairs = torch.tensor([[0, 1], [1, 2]])
    expected = expected + 0.5 * 0.7 * (se3_log(invert_se3(moved_poses[pairs[:, 0]]) @ moved_poses[pairs[:, 1]]) ** 2).sum()
    cost = total_cost(moved_poses, moved_depth, rays, INTRINSICS, graph, 1.0, MIN_DEPTH, prior, pairs, 0.7)
    assert cost == pytest.approx(float(expected), rel=1e-12)


# -- smoothness -----------------------------------------------------------------------------------
def test_adjoint_moves_a_twist_across_a_pose():
    """T exp(xi) T^-1 = exp(Ad_T xi)."""
    pose = random_poses(2, 8, spread=0.5)[1]
    xi = torch.tensor([0.01, -0.02, 0.03, 0.02, -0.01, 0.015], dtype=F64)
    torch.testing.assert_close(pose @ se3_exp(xi) @ invert_se3(pose), se3_exp(adjoint_se3(pose) @ xi), atol=1e-12, rtol=0)


def test_smoothness_jacobians_match_autograd_near_zero_residual():
    """First-order Jacobians (J_r^-1 ~ I): exact at a zero residual, off by O(|r|) next to it."""
    base = random_poses(2, 9)[1]
    for gap, tol in ((0.0, 1e-10), (1e-3, 5e-3)):
        second = base @ se3_exp(torch.full((6,), gap, dtype=F64))
        poses = torch.stack([base, second])
        pairs = torch.tensor([[0, 1]])
        residual, jac_a, jac_b = smoothness_terms(poses, pairs)
        assert residual.shape == (1, 6) and jac_a.shape == (1, 6, 6) and jac_b.shape == (1, 6, 6)

        def fn(xi):
            return smoothness_terms(poses @ se3_exp(xi), pairs)[0][0]

        jac = torch.autograd.functional.jacobian(fn, torch.zeros(2, 6, dtype=F64))  # [6, 2, 6]
        torch.testing.assert_close(jac_a[0], jac[:, 0], atol=tol, rtol=0)
        torch.testing.assert_close(jac_b[0], jac[:, 1], atol=tol, rtol=0)


# -- the Gauss-Newton step against a dense solve ---------------------------------------------------
def dense_problem(poses, depth, rays, graph, fixed, huber, prior=None, smooth_pairs=None, lambda_smooth=0.0):
    """Whitened Jacobian ``J [R, n]`` (free poses' xi, then every inverse depth) and residual ``r [R]`` of the
    linearised cost, the robust weights held at the current estimate (IRLS), built with autograd."""
    count, points = depth.shape
    free = [k for k in range(count) if not bool(fixed[k])]
    lin = reproject(poses, depth, rays, INTRINSICS, graph, MIN_DEPTH)
    norm = lin.residual.norm(dim=-1)
    weight = torch.where(lin.valid, graph.weight * torch.where(norm <= huber, 1.0, huber / norm), 0.0)  # independent of robust_weights
    sqrt_w = weight.sqrt()[..., None]

    def reprojection(xi_free, inverse_depth):
        xi = torch.zeros(count, 6, dtype=F64)
        xi[free] = xi_free.reshape(len(free), 6)
        return (sqrt_w * reproject(poses @ se3_exp(xi), inverse_depth, rays, INTRINSICS, graph, MIN_DEPTH).residual).reshape(-1)

    zero = torch.zeros(len(free) * 6, dtype=F64)
    jac_pose, jac_depth = torch.autograd.functional.jacobian(reprojection, (zero, depth))
    jacobian = [torch.cat([jac_pose, jac_depth.reshape(jac_depth.shape[0], -1)], dim=1)]
    residual = [reprojection(zero, depth)]
    if prior is not None:
        sqrt_p = prior.weight.reshape(-1).sqrt()
        residual.append(sqrt_p * (depth - prior.inverse_depth).reshape(-1))
        jacobian.append(torch.cat([torch.zeros(count * points, len(free) * 6, dtype=F64), torch.diag(sqrt_p)], dim=1))
    if smooth_pairs is not None:
        smooth_residual, jac_a, jac_b = smoothness_terms(poses, smooth_pairs)  # their first-order Jacobians
        for s, (a, b) in enumerate(smooth_pairs.tolist()):
            rows = torch.zeros(6, len(free) * 6 + count * points, dtype=F64)
            for k, jac in ((a, jac_a[s]), (b, jac_b[s])):
                if k in free:
                    col = free.index(k) * 6
                    rows[:, col : col + 6] += jac
            residual.append(lambda_smooth**0.5 * smooth_residual[s])
            jacobian.append(lambda_smooth**0.5 * rows)
    return torch.cat(jacobian), torch.cat(residual), free


def split_solution(solution, free, count, points):
    pose_update = torch.zeros(count, 6, dtype=F64)
    pose_update[free] = solution[: 6 * len(free)].reshape(-1, 6)
    return pose_update, solution[6 * len(free) :].reshape(count, points)


def small_problem(seed, count=3, with_prior=True):
    poses, depth, rays = random_poses(count, seed), random_inverse_depth(count, 48, seed), scene_rays()
    graph = exact_graph(poses, depth, rays, weight_seed=seed)
    noisy = graph.target + torch.randn(graph.target.shape, generator=torch.Generator().manual_seed(seed), dtype=F64) * 0.3
    graph = Graph(graph.source, graph.target_frame, noisy, graph.weight)
    start_poses, start_depth = perturb(poses, depth, seed, pose_scale=0.03)
    prior = DepthPrior(depth * 1.05, 0.5 * torch.rand(depth.shape, generator=torch.Generator().manual_seed(seed), dtype=F64)) if with_prior else None
    return start_poses, start_depth, rays, graph, prior


@pytest.mark.parametrize("seed", [0, 1])
def test_schur_step_equals_dense_normal_equations_without_lm(seed):
    """With lm = 0 the reduced system's damping is ep on the pose diagonal: the same as a dense solve of
    (J^T J + diag(ep on poses, depth damping on depths)) dx = -J^T r (robust weights frozen, IRLS)."""
    poses, depth, rays, graph, prior = small_problem(seed)
    fixed = torch.tensor([True, False, False])
    pairs = torch.tensor([[0, 1], [1, 2]])
    damping = Damping(lm=0.0, epsilon=0.05, depth=1e-4)
    huber = 2.0  # with the 0.3 px noise and the perturbation some residuals are beyond it
    lin = reproject(poses, depth, rays, INTRINSICS, graph, MIN_DEPTH)
    assert 0.05 < float((lin.residual.norm(dim=-1) > huber).double().mean()) < 0.95
    step = gauss_newton_step(poses, depth, rays, INTRINSICS, graph, fixed, huber, MIN_DEPTH, damping, prior, pairs, 0.2)

    jacobian, residual, free = dense_problem(poses, depth, rays, graph, fixed, huber, prior, pairs, 0.2)
    normal = jacobian.T @ jacobian
    diag = torch.cat([torch.full((6 * len(free),), damping.epsilon, dtype=F64), torch.full((depth.numel(),), damping.depth, dtype=F64)])
    solution = torch.linalg.solve(normal + torch.diag(diag), -jacobian.T @ residual)
    pose_update, depth_update = split_solution(solution, free, *depth.shape)
    torch.testing.assert_close(step.pose_update, pose_update, atol=1e-9, rtol=1e-7)
    torch.testing.assert_close(step.depth_update, depth_update, atol=1e-9, rtol=1e-7)
    # The depth information is the undamped diagonal of the depth block (reprojection + prior).
    depth_block = normal[6 * len(free) :, 6 * len(free) :].diagonal().reshape(depth.shape)
    torch.testing.assert_close(step.depth_information, depth_block, atol=1e-9, rtol=1e-9)


def test_step_linearised_in_edge_chunks_equals_one_chunk(monkeypatch):
    """The step builds its normal equations over chunks of edges (memory bound): the chunking changes nothing."""
    import ggd_flow.tracking.bundle_adjustment as ba

    poses, depth, rays, graph, prior = small_problem(0, count=4)
    fixed = torch.tensor([True, False, False, False])
    args = (poses, depth, rays, INTRINSICS, graph, fixed, 2.0, MIN_DEPTH, Damping(), prior, torch.tensor([[0, 1], [1, 2]]), 0.2)
    whole = gauss_newton_step(*args)
    monkeypatch.setattr(ba, "EDGE_CHUNK", 5)
    assert graph.source.numel() > 2 * ba.EDGE_CHUNK
    chunked = gauss_newton_step(*args)
    torch.testing.assert_close(chunked.pose_update, whole.pose_update, atol=1e-10, rtol=1e-9)
    torch.testing.assert_close(chunked.depth_update, whole.depth_update, atol=1e-10, rtol=1e-9)
    assert chunked.active_edges == whole.active_edges


def test_schur_step_with_lm_damps_the_reduced_diagonal():
    """lm > 0: the dense reference eliminates the depths itself and damps diag(S) the same way."""
    poses, depth, rays, graph, prior = small_problem(2, count=4)
    fixed = torch.tensor([True, False, False, False])
    damping = Damping(lm=0.3, epsilon=0.01, depth=1e-3)
    step = gauss_newton_step(poses, depth, rays, INTRINSICS, graph, fixed, 2.0, MIN_DEPTH, damping, prior)
    jacobian, residual, free = dense_problem(poses, depth, rays, graph, fixed, 2.0, prior)
    n_pose = 6 * len(free)
    normal, gradient = jacobian.T @ jacobian, jacobian.T @ residual
    a, b = normal[:n_pose, :n_pose], normal[:n_pose, n_pose:]
    d = normal[n_pose:, n_pose:] + damping.depth * torch.eye(depth.numel(), dtype=F64)
    assert float((d - torch.diag(d.diagonal())).abs().max()) < 1e-12  # the depth block is diagonal
    d_inv = 1.0 / d.diagonal()
    schur = a - (b * d_inv) @ b.T
    schur = schur + torch.diag(damping.epsilon + damping.lm * schur.diagonal())
    pose_solution = torch.linalg.solve(schur, -(gradient[:n_pose] - (b * d_inv) @ gradient[n_pose:]))
    depth_solution = -d_inv * (gradient[n_pose:] + b.T @ pose_solution)
    pose_update, depth_update = split_solution(torch.cat([pose_solution, depth_solution]), free, *depth.shape)
    torch.testing.assert_close(step.pose_update, pose_update, atol=1e-9, rtol=1e-7)
    torch.testing.assert_close(step.depth_update, depth_update, atol=1e-9, rtol=1e-7)


def test_step_with_every_pose_fixed_only_moves_depths():
    poses, depth, rays, graph, prior = small_problem(3)
    step = gauss_newton_step(poses, depth, rays, INTRINSICS, graph, torch.ones(3, dtype=torch.bool), 1.0, MIN_DEPTH, Damping(), prior)
    assert float(step.pose_update.abs().max()) == 0.0 and float(step.depth_update.abs().max()) > 0
    # Then it is a per-pixel (structure-only) Gauss-Newton step: -g / (H + damping).
    jacobian, residual, _ = dense_problem(poses, depth, rays, graph, torch.ones(3, dtype=torch.bool), 1.0, prior)
    expected = -(jacobian.T @ residual) / ((jacobian**2).sum(0) + Damping().depth)
    torch.testing.assert_close(step.depth_update.reshape(-1), expected, atol=1e-9, rtol=1e-7)


def test_step_rejects_wrong_fixed_mask():
    poses, depth, rays, graph, _ = small_problem(0)
    with pytest.raises(AssertionError, match="fixed"):
        gauss_newton_step(poses, depth, rays, INTRINSICS, graph, torch.tensor([True, False]), 1.0, MIN_DEPTH, Damping())


# -- Gauss-Newton recovers the truth -----------------------------------------------------------------
def solve(poses, depth, rays, graph, fixed, iterations, damping=Damping(lm=1e-4, epsilon=1e-6, depth=1e-9), **kwargs):
    for _ in range(iterations):
        step = gauss_newton_step(poses, depth, rays, INTRINSICS, graph, fixed, damping=damping, min_depth=MIN_DEPTH, **kwargs)
        poses, depth = apply_update(poses, depth, step)
    return poses, depth


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bundle_adjustment_recovers_truth_with_two_fixed_poses(seed):
    """Two fixed poses fix the gauge, scale included: poses and inverse depths come back exactly."""
    count = 4
    truth_poses, truth_depth, rays = random_poses(count, seed), random_inverse_depth(count, 48, seed), scene_rays()
    graph = exact_graph(truth_poses, truth_depth, rays, weight_seed=seed)
    poses, depth = perturb(truth_poses, truth_depth, seed, keep=2)
    start_error = float((se3_log(invert_se3(truth_poses) @ poses)).abs().max())
    assert start_error > 1e-2
    fixed = torch.tensor([True, True, False, False])
    poses, depth = solve(poses, depth, rays, graph, fixed, 10, huber=1.0)
    torch.testing.assert_close(poses, truth_poses, atol=1e-8, rtol=0)
    torch.testing.assert_close(depth, truth_depth, atol=1e-8, rtol=0)
    assert total_cost(poses, depth, rays, INTRINSICS, graph, 1.0, MIN_DEPTH) < 1e-16


def test_bundle_adjustment_recovers_truth_up_to_scale_with_one_fixed_pose():
    """Only the first pose fixed: the scale is a free gauge; after normalise_scale both solutions agree."""
    count = 4
    truth_poses, truth_depth, rays = random_poses(count, 11), random_inverse_depth(count, 48, 11), scene_rays()
    graph = exact_graph(truth_poses, truth_depth, rays)
    poses, depth = perturb(truth_poses, truth_depth, 11, keep=1)
    fixed = torch.tensor([True, False, False, False])
    poses, depth = solve(poses, depth, rays, graph, fixed, 12, huber=1.0)
    assert total_cost(poses, depth, rays, INTRINSICS, graph, 1.0, MIN_DEPTH) < 1e-14
    everything = torch.ones_like(depth, dtype=torch.bool)
    got_poses, got_depth = normalise_scale(poses, depth, 0, everything)
    want_poses, want_depth = normalise_scale(truth_poses, truth_depth, 0, everything)
    torch.testing.assert_close(got_poses, want_poses, atol=1e-7, rtol=0)
    torch.testing.assert_close(got_depth, want_depth, atol=1e-7, rtol=0)


def test_bundle_adjustment_ignores_zero_weight_outliers():
    """Edges' correspondences with weight 0 (dynamic pixels) may be anything: the solution is unchanged."""
    count = 3
    truth_poses, truth_depth, rays = random_poses(count, 21), random_inverse_depth(count, 48, 21), scene_rays()
    graph = exact_graph(truth_poses, truth_depth, rays)
    target, weight = graph.target.clone(), graph.weight.clone()
    moving = torch.zeros_like(weight, dtype=torch.bool)
    moving[:, 10:18] = True  # the same grid pixels in every edge: an object
    target[moving] += 15.0
    weight[moving] = 0.0
    graph = Graph(graph.source, graph.target_frame, target, weight)
    poses, depth = perturb(truth_poses, truth_depth, 21, keep=2)
    poses, depth = solve(poses, depth, rays, graph, torch.tensor([True, True, False]), 10, huber=1.0)
    torch.testing.assert_close(poses, truth_poses, atol=1e-8, rtol=0)
    torch.testing.assert_close(depth[:, :10], truth_depth[:, :10], atol=1e-8, rtol=0)


def test_apply_update_is_right_multiplied_and_clamps_depth():
    poses = random_poses(2, 30)
    depth = torch.tensor([[0.5, 0.01], [1.0, 2.0]], dtype=F64)
    update = torch.tensor([[0.0] * 6, [0.1, 0.0, 0.0, 0.0, 0.2, 0.0]], dtype=F64)
    step = StepResult(update, torch.tensor([[0.1, -0.5], [0.0, -3.0]], dtype=F64), torch.zeros(2, 2, dtype=F64), 1)
    new_poses, new_depth = apply_update(poses, depth, step, min_inverse_depth=1e-3)
    torch.testing.assert_close(new_poses[1], poses[1] @ se3_exp(update[1]))
    torch.testing.assert_close(new_poses[0], poses[0])
    torch.testing.assert_close(new_depth, torch.tensor([[0.6, 1e-3], [1.0, 1e-3]], dtype=F64))


# -- scale gauge -------------------------------------------------------------------------------------
def test_normalise_scale_keeps_the_reprojection_cost_and_sets_mean_inverse_depth_to_one():
    poses, depth, rays = random_poses(3, 40), random_inverse_depth(3, 48, 40) * 3.0, scene_rays()
    graph = exact_graph(*perturb(poses, depth, 40), rays)  # a non-zero cost at (poses, depth)
    observed = torch.rand(depth.shape, generator=torch.Generator().manual_seed(40)) > 0.3
    before = total_cost(poses, depth, rays, INTRINSICS, graph, 1.0, MIN_DEPTH)
    new_poses, new_depth = normalise_scale(poses, depth, 1, observed)
    assert before > 1.0
    assert total_cost(new_poses, new_depth, rays, INTRINSICS, graph, 1.0, MIN_DEPTH) == pytest.approx(before, rel=1e-10)
    assert float(new_depth[observed].mean()) == pytest.approx(1.0, rel=1e-12)
    torch.testing.assert_close(new_poses[1], poses[1])  # the anchor stays
    torch.testing.assert_close(new_poses[:, :3, :3], poses[:, :3, :3])  # rotations never change
    # Camera centres are scaled about the anchor's by the mean inverse depth.
    factor = depth[observed].mean()
    torch.testing.assert_close(new_poses[:, :3, 3] - poses[1, :3, 3], factor * (poses[:, :3, 3] - poses[1, :3, 3]))


def test_normalise_scale_without_observations_changes_nothing():
    poses, depth = random_poses(2, 41), random_inverse_depth(2, 48, 41)
    new_poses, new_depth = normalise_scale(poses, depth, 0, torch.zeros(depth.shape, dtype=torch.bool))
    assert torch.equal(new_poses, poses) and torch.equal(new_depth, depth)


# -- Graph --------------------------------------------------------------------------------------------
def test_graph_rejects_wrong_shapes():
    src, dst = torch.tensor([0, 1]), torch.tensor([1, 0])
    good_target, good_weight = torch.zeros(2, 5, 2), torch.ones(2, 5)
    Graph(src, dst, good_target, good_weight)  # smoke
    with pytest.raises(AssertionError, match="target_frame"):
        Graph(src, torch.tensor([1]), good_target, good_weight)
    with pytest.raises(AssertionError, match="target is"):
        Graph(src, dst, torch.zeros(2, 5, 3), good_weight)
    with pytest.raises(AssertionError, match="target is"):
        Graph(src, dst, torch.zeros(3, 5, 2), good_weight)
    with pytest.raises(AssertionError, match="target is"):
        Graph(src, dst, torch.zeros(2, 10), good_weight)
    with pytest.raises(AssertionError, match="weight"):
        Graph(src, dst, good_target, torch.ones(2, 4))


# -- motion-only refinement -------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_motion_only_step_recovers_a_perturbed_pose(seed):
    keyframes, depth, rays = random_poses(3, 50 + seed), random_inverse_depth(3, 48, 50 + seed), scene_rays()
    truth = keyframes[2]
    keyframes, depth = keyframes[:2], depth[:2]
    probe = Graph(torch.arange(2), torch.full((2,), 2), torch.zeros(2, 48, 2, dtype=F64), torch.ones(2, 48, dtype=F64))
    full = torch.cat([keyframes, truth[None]])
    target = reproject(full, torch.cat([depth, torch.ones(1, 48, dtype=F64)]), rays, INTRINSICS, probe, MIN_DEPTH).residual
    weight = torch.ones(2, 48, dtype=F64)
    pose = truth @ se3_exp(torch.tensor([0.03, -0.02, 0.02, 0.02, -0.03, 0.01], dtype=F64))
    weights = []
    for _ in range(8):
        pose, weight_sum = motion_only_step(pose, keyframes, depth, rays, INTRINSICS, target, weight, 5.0, MIN_DEPTH)
        weights.append(weight_sum)
    assert pose.shape == (4, 4) and pose.dtype == F64
    torch.testing.assert_close(pose, truth, atol=1e-9, rtol=0)
    assert weights[-1] == pytest.approx(2 * 48)  # every point valid, inside the Huber threshold


def test_motion_only_step_with_no_weight_stays_put():
    keyframes, depth, rays = random_poses(2, 60), random_inverse_depth(2, 48, 60), scene_rays()
    pose = random_poses(3, 61)[2]
    target = torch.rand(2, 48, 2, dtype=F64) * 30
    new_pose, weight_sum = motion_only_step(pose, keyframes, depth, rays, INTRINSICS, target, torch.zeros(2, 48, dtype=F64), 1.5, MIN_DEPTH)
    assert weight_sum == 0.0 and bool(torch.isfinite(new_pose).all())
    torch.testing.assert_close(new_pose, pose, atol=1e-12, rtol=0)


# -- correspondences ---------------------------------------------------------------------------------
def test_grid_pixels_are_the_cell_centres():
    grid = grid_pixels((10, 13), 4)
    assert grid.shape == (2, 3, 2) and grid.dtype == np.float32
    np.testing.assert_array_equal(grid[..., 0], [[1.5, 5.5, 9.5]] * 2)
    np.testing.assert_array_equal(grid[..., 1], [[1.5] * 3, [5.5] * 3])
    np.testing.assert_array_equal(grid_pixels((3, 3), 1)[2, 1], [1.0, 2.0])  # stride 1: the pixels themselves
    with pytest.raises(AssertionError, match="no 8-pixel grid cell"):
        grid_pixels((7, 100), 8)


def test_pool_to_cells_averages_each_cell_and_drops_the_remainder():
    image = np.arange(10 * 13, dtype=np.float32).reshape(10, 13)
    pooled = pool_to_cells(image, 4)
    assert pooled.shape == (2, 3) and pooled.dtype == np.float32
    assert pooled[1, 2] == pytest.approx(image[4:8, 8:12].mean())
    # The mean of pixel coordinates over a cell is the cell's centre (grid_pixels).
    v, u = np.mgrid[0:10, 0:13].astype(np.float32)
    np.testing.assert_allclose(pool_to_cells(np.stack([u, v], -1), 4), grid_pixels((10, 13), 4))
    stacked = pool_to_cells(np.ones((8, 8, 3), np.uint8), 4)  # trailing channels and integer input
    assert stacked.shape == (2, 2, 3) and stacked.dtype == np.float32 and np.all(stacked == 1.0)


def affine_flow(hw, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward flow x -> A x + b (as a displacement) and its exact inverse, as displacements, ``[H, W, 2]``."""
    v, u = np.mgrid[0 : hw[0], 0 : hw[1]].astype(np.float64)
    x = np.stack([u, v], -1)
    forward = x @ a.T + b - x
    inverse = np.linalg.inv(a)
    backward = (x - b) @ inverse.T - x
    return forward.astype(np.float32), backward.astype(np.float32)


def test_consistent_correspondences_with_constant_flow_are_exact():
    hw = (40, 48)
    forward = np.zeros(hw + (2,), np.float32)
    forward[..., 0], forward[..., 1] = 2.25, -1.5
    corr = consistent_correspondences(forward, -forward, 8, 1.0)
    assert isinstance(corr, Correspondences)
    assert corr.target.shape == (5, 6, 2) and corr.confidence.shape == (5, 6)
    assert corr.target.dtype == np.float32 and corr.confidence.dtype == np.float32
    np.testing.assert_allclose(corr.target, grid_pixels(hw, 8) + np.array([2.25, -1.5], np.float32), atol=1e-6)
    np.testing.assert_allclose(corr.confidence, 1.0)


def test_consistent_correspondences_with_affine_flow_are_exact():
    hw = (48, 64)
    a = np.array([[1.03, 0.02], [-0.015, 0.98]])
    b = np.array([1.7, -0.8])
    forward, backward = affine_flow(hw, a, b)
    corr = consistent_correspondences(forward, backward, 8, 1.0)
    grid = grid_pixels(hw, 8).astype(np.float64)
    np.testing.assert_allclose(corr.target, grid @ a.T + b, atol=1e-4)  # the mean of an affine flow: its value at the centre
    inside = corr.confidence > 0
    assert inside.mean() > 0.8
    np.testing.assert_allclose(corr.confidence[inside], 1.0, atol=1e-3)  # cv2.remap's 1/32-pixel interpolation steps


def test_consistent_correspondences_low_confidence_where_backward_disagrees():
    hw = (32, 40)
    forward = np.full(hw + (2,), 1.0, np.float32)
    backward = -forward.copy()
    backward[:16, :, 0] += 3.0  # the round trip misses by 3 px in the top half of frame j
    corr = consistent_correspondences(forward, backward, 8, 1.0)
    target_v = corr.target[..., 1]
    good, bad = target_v > 17.0, target_v < 15.0
    assert good.any() and bad.any()
    np.testing.assert_allclose(corr.confidence[good & (corr.target[..., 0] <= 39)], 1.0)
    np.testing.assert_allclose(corr.confidence[bad], 1.0 / (1.0 + 3.0**2), rtol=1e-5)
    # sigma scales the tolerance
    loose = consistent_correspondences(forward, backward, 8, 3.0)
    np.testing.assert_allclose(loose.confidence[bad], 0.5, rtol=1e-5)


def test_consistent_correspondences_leaving_the_image_get_zero_confidence():
    hw = (32, 40)
    forward = np.zeros(hw + (2,), np.float32)
    forward[..., 0] = 10.0  # grid u = 3.5 ... 35.5 -> 13.5 ... 45.5, the image ends at 39
    corr = consistent_correspondences(forward, -forward, 8, 1.0)
    leaves = corr.target[..., 0] > hw[1] - 1
    assert leaves.any() and (~leaves).any()
    assert np.all(corr.confidence[leaves] == 0.0) and np.all(corr.confidence[~leaves] > 0.99)
    up = np.zeros(hw + (2,), np.float32)
    up[..., 1] = -20.0
    assert np.all(consistent_correspondences(up, -up, 8, 1.0).confidence[0] == 0.0)  # v < 0


def test_consistent_correspondences_rejects_mismatched_flows():
    with pytest.raises(AssertionError, match="flows must be"):
        consistent_correspondences(np.zeros((8, 8, 2), np.float32), np.zeros((8, 9, 2), np.float32), 4, 1.0)
    with pytest.raises(AssertionError, match="flows must be"):
        consistent_correspondences(np.zeros((8, 8, 3), np.float32), np.zeros((8, 8, 3), np.float32), 4, 1.0)


def test_sample_bilinear_interpolates_and_replicates_the_border():
    image = np.arange(12, dtype=np.float32).reshape(3, 4, 1)
    points = np.array([[[1.5, 1.0], [0.0, 0.0], [10.0, 1.0]]], np.float32)
    np.testing.assert_allclose(sample_bilinear(image, points)[..., 0], [[5.5, 0.0, 7.0]], atol=1e-6)


def textured_image(hw, seed=0) -> np.ndarray:  # [H, W] uint8, smooth random texture
    noise = np.random.default_rng(seed).normal(size=(hw[0] // 4 + 4, hw[1] // 4 + 4)).astype(np.float32)
    big = cv2.resize(noise, (hw[1] + 16, hw[0] + 16), interpolation=cv2.INTER_CUBIC)
    big = cv2.GaussianBlur(big, (0, 0), 1.0)
    big = (big - big.min()) / (big.max() - big.min())
    return (255 * big).astype(np.uint8)


@pytest.mark.parametrize("shift", [(2.5, -1.5), (-4.0, 3.25)])
def test_dis_correspondences_recover_a_shift(shift):
    hw = (96, 128)
    big = textured_image(hw)
    matrix = np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]], np.float32)
    gray_i = big[8 : 8 + hw[0], 8 : 8 + hw[1]].copy()
    gray_j = cv2.warpAffine(big, matrix, big.shape[::-1], flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)[8 : 8 + hw[0], 8 : 8 + hw[1]].copy()
    source = DisCorrespondences(stride=8, sigma=1.0, preset="medium", finest_scale=0)
    forward, backward = source(gray_i, gray_j)
    grid = grid_pixels(hw, 8)
    assert forward.target.shape == (12, 16, 2) and backward.confidence.shape == (12, 16)
    interior = (slice(1, -1), slice(1, -1))
    motion = (forward.target - grid)[interior].reshape(-1, 2)
    np.testing.assert_allclose(np.median(motion, axis=0), shift, atol=0.3)
    assert np.mean(np.linalg.norm(motion - shift, axis=1) < 0.3) > 0.9
    back = (backward.target - grid)[interior].reshape(-1, 2)
    np.testing.assert_allclose(np.median(back, axis=0), -np.asarray(shift), atol=0.3)
    assert np.median(forward.confidence[interior]) > 0.9
