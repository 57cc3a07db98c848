"""ggd_flow.geometry_torch against its numpy float64 references in ggd_flow.geometry, and those
references against scipy (matrix exponential, rotation vectors) as an independent check."""

import numpy as np
import pytest
import scipy.linalg
import torch
from scipy.spatial.transform import Rotation

from ggd_flow import geometry as g
from ggd_flow import geometry_torch as gt

TOLERANCE = {torch.float64: 1e-10, torch.float32: 1e-5}
DTYPES = list(TOLERANCE)
NEAR_PI = np.pi - 1e-6
ANGLES = np.array([0.0, 1e-9, 1e-6, 0.99 * g.SMALL_ANGLE, 1.01 * g.SMALL_ANGLE, 0.3, 1.0, np.pi / 2, 2.5, NEAR_PI])
"""Rotation angles every batch contains: zero, tiny, either side of the series threshold, generic, near pi."""
LOG_SCALES = np.array([0.0, 1e-9, -1e-6, 0.99 * g.SMALL_SIM3, -1.01 * g.SMALL_SIM3, 0.5, -1.0, 2.0])


def rotation_vectors(seed: int) -> np.ndarray:  # [2, len(ANGLES), 3]
    """Each of ANGLES about a random axis, twice: a batch with two leading dimensions."""
    axes = np.random.default_rng(seed).normal(size=(2, len(ANGLES), 3))
    return ANGLES[:, None] * axes / np.linalg.norm(axes, axis=-1, keepdims=True)


def se3_tangents(seed: int) -> np.ndarray:  # [2, len(ANGLES), 6]
    phi = rotation_vectors(seed)
    rho = np.random.default_rng(seed + 100).normal(size=phi.shape)
    return np.concatenate([rho, phi], axis=-1)


def sim3_tangents(seed: int) -> np.ndarray:  # [len(LOG_SCALES), 2 * len(ANGLES), 7]
    """Every log-scale of LOG_SCALES with every rotation of :func:`rotation_vectors`."""
    xi = np.broadcast_to(se3_tangents(seed).reshape(1, -1, 6), (len(LOG_SCALES), 2 * len(ANGLES), 6))
    sigma = np.broadcast_to(LOG_SCALES[:, None, None], xi.shape[:-1] + (1,))
    return np.concatenate([xi, sigma], axis=-1)


numpy_warnings_are_errors = pytest.mark.filterwarnings("error")
"""For the references: no 0/0 or overflow may hide in the unused branches of their np.where."""


def as_tensor(array: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    return torch.tensor(array, dtype=dtype)


def reference_input(tensor: torch.Tensor) -> np.ndarray:
    """The exact values a (possibly float32) tensor holds, as float64 for the numpy reference."""
    return tensor.detach().double().numpy()


def assert_matches(actual: torch.Tensor, expected: np.ndarray, dtype: torch.dtype) -> None:
    assert actual.dtype == dtype
    assert tuple(actual.shape) == expected.shape
    tolerance = TOLERANCE[dtype]
    np.testing.assert_allclose(reference_input(actual), expected, rtol=tolerance, atol=tolerance)


def twist_matrix(xi: np.ndarray) -> np.ndarray:  # [6] or [7] -> [4, 4]
    """The Lie algebra element: ``[[skew(phi) + sigma I, rho], [0, 0]]`` (sigma = 0 for SE(3))."""
    x, y, z = xi[3:6]
    m = np.zeros((4, 4))
    m[:3, :3] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
    if xi.shape[0] == 7:
        m[:3, :3] += xi[6] * np.eye(3)
    m[:3, 3] = xi[:3]
    return m


# ---------------------------------------------------------------- smoke


def test_smoke_identity_and_a_known_point():
    assert torch.equal(gt.se3_exp(torch.zeros(6)), torch.eye(4))
    assert torch.equal(gt.sim3_exp(torch.zeros(7)), torch.eye(4))
    assert torch.equal(gt.so3_log(torch.eye(3)), torch.zeros(3))
    quarter_turn_z = gt.so3_exp(torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64))
    torch.testing.assert_close(quarter_turn_z @ torch.tensor([1.0, 0, 0], dtype=torch.float64),
                               torch.tensor([0.0, 1, 0], dtype=torch.float64))
    uv, depth = gt.project(torch.tensor([0.5, -0.25, 2.0]), torch.tensor([100.0, 200.0, 31.5, 23.5]))
    torch.testing.assert_close(uv, torch.tensor([56.5, -1.5]))
    assert depth.item() == 2.0


def test_twist_matrix_helper_is_the_hat_operator():
    xi = np.array([1.0, 2.0, 3.0, 0.4, -0.5, 0.6])
    v = np.array([0.3, 0.2, -0.1])
    np.testing.assert_allclose(twist_matrix(xi)[:3, :3] @ v, np.cross(xi[3:], v))


# ---------------------------------------------------------------- numpy references vs scipy


@numpy_warnings_are_errors
def test_se3_exp_reference_is_the_matrix_exponential():
    for xi in se3_tangents(seed=0).reshape(-1, 6):
        np.testing.assert_allclose(g.se3_exp(xi), scipy.linalg.expm(twist_matrix(xi)), rtol=0, atol=1e-12)


@numpy_warnings_are_errors
def test_sim3_exp_reference_is_the_matrix_exponential():
    for xi in sim3_tangents(seed=1).reshape(-1, 7):
        expected = scipy.linalg.expm(twist_matrix(xi))
        np.testing.assert_allclose(g.sim3_exp(xi), expected, rtol=1e-12, atol=1e-12)


@numpy_warnings_are_errors
def test_so3_log_reference_matches_scipy_rotation_vectors():
    phi = rotation_vectors(seed=2).reshape(-1, 3)
    rot = g.so3_exp(phi)
    np.testing.assert_allclose(rot, Rotation.from_rotvec(phi).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(g.so3_log(rot), Rotation.from_matrix(rot).as_rotvec(), atol=1e-9)
    np.testing.assert_allclose(g.so3_log(rot), phi, atol=1e-9)


@numpy_warnings_are_errors
def test_reference_logs_invert_exps():
    xi = sim3_tangents(seed=3)
    np.testing.assert_allclose(g.se3_log(g.se3_exp(xi[..., :6])), xi[..., :6], atol=1e-9)
    np.testing.assert_allclose(g.sim3_log(g.sim3_exp(xi)), xi, atol=1e-9)
    # Exactly pi: either axis sign is right, the rotation must come back.
    for half_turn in (np.diag([1.0, -1, -1]), np.diag([-1.0, -1, 1]), g.so3_exp(np.array([np.pi, 0, 0]))):
        phi = g.so3_log(half_turn)
        assert np.isclose(np.linalg.norm(phi), np.pi)
        np.testing.assert_allclose(g.so3_exp(phi), half_turn, atol=1e-12)


# ---------------------------------------------------------------- torch vs numpy references


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize(
    "torch_exp, numpy_exp, tangents",
    [
        (gt.so3_exp, g.so3_exp, rotation_vectors),
        (gt.se3_exp, g.se3_exp, se3_tangents),
        (gt.sim3_exp, g.sim3_exp, sim3_tangents),
    ],
    ids=["so3", "se3", "sim3"],
)
def test_exp_matches_reference(dtype, torch_exp, numpy_exp, tangents):
    xi = as_tensor(tangents(seed=4), dtype)
    assert_matches(torch_exp(xi), numpy_exp(reference_input(xi)), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize(
    "torch_log, numpy_log, numpy_exp, tangents",
    [
        (gt.so3_log, g.so3_log, g.so3_exp, rotation_vectors),
        (gt.se3_log, g.se3_log, g.se3_exp, se3_tangents),
        (gt.sim3_log, g.sim3_log, g.sim3_exp, sim3_tangents),
    ],
    ids=["so3", "se3", "sim3"],
)
def test_log_matches_reference(dtype, torch_log, numpy_log, numpy_exp, tangents):
    matrices = as_tensor(numpy_exp(tangents(seed=5)), dtype)
    assert_matches(torch_log(matrices), numpy_log(reference_input(matrices)), dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_logs_invert_exps_and_exps_invert_logs(dtype):
    xi = as_tensor(sim3_tangents(seed=6), dtype)
    tolerance = dict(rtol=TOLERANCE[dtype], atol=TOLERANCE[dtype])
    for exp, log, tangent in ((gt.so3_exp, gt.so3_log, xi[..., 3:6]), (gt.se3_exp, gt.se3_log, xi[..., :6]),
                              (gt.sim3_exp, gt.sim3_log, xi)):
        # Angles stay below pi (NEAR_PI is the largest), so log(exp(xi)) is xi itself.
        torch.testing.assert_close(log(exp(tangent)), tangent, **tolerance)
        matrices = exp(tangent)
        torch.testing.assert_close(exp(log(matrices)), matrices, **tolerance)


@pytest.mark.parametrize("dtype", DTYPES)
def test_skew_is_the_cross_product(dtype):
    v, w = as_tensor(np.random.default_rng(7).normal(size=(2, 5, 4, 3)), dtype)
    assert_matches(gt.skew(v) @ w[..., None], np.cross(reference_input(v), reference_input(w))[..., None], dtype)


@pytest.mark.parametrize("dtype", DTYPES)
def test_compose_invert_and_transform_points_match_reference(dtype):
    poses = as_tensor(g.se3_exp(se3_tangents(seed=8)), dtype)
    similarities = as_tensor(g.sim3_exp(sim3_tangents(seed=9)[::4, ::2]), dtype)  # [2, 10, 4, 4] like poses
    poses_np, similarities_np = reference_input(poses), reference_input(similarities)
    assert_matches(gt.compose(poses, similarities), poses_np @ similarities_np, dtype)
    assert_matches(gt.compose(poses[:1], similarities), poses_np[:1] @ similarities_np, dtype)
    assert_matches(gt.invert_se3(poses), g.invert_pose(poses_np), dtype)
    assert_matches(gt.invert_sim3(similarities), np.linalg.inv(similarities_np), dtype)
    points = as_tensor(np.random.default_rng(10).normal(size=poses.shape[:-2] + (7, 3)), dtype)
    points_np = reference_input(points)
    expected = np.stack([np.stack([g.transform_points(p, x) for p, x in zip(pose_row, point_row)])
                         for pose_row, point_row in zip(poses_np, points_np)])
    assert_matches(gt.transform_points(poses, points), expected, dtype)
    # One transform for many point sets broadcasts.
    assert_matches(gt.transform_points(poses[0, 0], points), g.transform_points(poses_np[0, 0], points_np), dtype)


def camera_and_points(dtype: torch.dtype) -> tuple[np.ndarray, torch.Tensor]:
    """K for a 48x64 image and points in front of the camera ``[3, 5, 3]``, one on the optical axis."""
    intrinsics = g.intrinsics_matrix(100.0, 110.0, 31.5, 23.5)
    rng = np.random.default_rng(11)
    points = np.concatenate([rng.normal(size=(3, 5, 2)), rng.uniform(0.5, 5.0, size=(3, 5, 1))], axis=-1)
    points[0, 0, :2] = 0.0
    return intrinsics, as_tensor(points, dtype)


def pinhole_vector(intrinsics: np.ndarray, dtype: torch.dtype) -> torch.Tensor:  # [4] (fx, fy, cx, cy)
    return as_tensor(intrinsics[[0, 1, 0, 1], [0, 1, 2, 2]], dtype)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("form", ["matrix", "vector"])
def test_project_and_backproject_match_reference(dtype, form):
    intrinsics, points = camera_and_points(dtype)
    camera = as_tensor(intrinsics, torch.float64) if form == "matrix" else pinhole_vector(intrinsics, torch.float64)
    uv, depth = gt.project(points, camera)
    uv_np, depth_np = g.project(reference_input(points), intrinsics)
    assert_matches(uv, uv_np, dtype)
    assert_matches(depth, depth_np, dtype)
    # The numpy backproject works on the whole pixel grid of a depth map.
    depth_map = np.random.default_rng(12).uniform(1.0, 5.0, size=(48, 64))
    v, u = np.mgrid[0:48, 0:64]
    grid = as_tensor(np.stack([u, v], axis=-1), dtype)
    expected = g.backproject(reference_input(as_tensor(depth_map, dtype)), intrinsics)
    assert_matches(gt.backproject(grid, as_tensor(depth_map, dtype), camera), expected, dtype)
    inverse = as_tensor(1 / depth_map, dtype)
    assert_matches(gt.backproject_inverse_depth(grid, inverse, camera),
                   g.backproject(1 / reference_input(inverse), intrinsics), dtype)


def test_project_inverts_backproject_with_batched_cameras():
    cameras = torch.tensor([[100.0, 110.0, 31.5, 23.5], [50.0, 55.0, 15.25, 11.25]], dtype=torch.float64)
    uv = torch.rand(2, 9, 2, dtype=torch.float64) * 40
    inverse_depth = torch.rand(2, 9, dtype=torch.float64) + 0.1
    points = gt.backproject_inverse_depth(uv, inverse_depth, cameras[:, None])
    projected, depth = gt.project(points, cameras[:, None])
    torch.testing.assert_close(projected, uv)
    torch.testing.assert_close(depth, 1 / inverse_depth)


def test_project_jacobian_matches_autograd():
    intrinsics, points = camera_and_points(torch.float64)
    fx, fy, cx, cy = pinhole_vector(intrinsics, torch.float64)
    flat = points.reshape(-1, 3)
    full = torch.autograd.functional.jacobian(lambda p: gt.project(p, torch.stack([fx, fy, cx, cy]))[0], flat)
    per_point = full.diagonal(dim1=0, dim2=2).permute(2, 0, 1)  # [M, 2, M, 3] -> [M, 2, 3]
    torch.testing.assert_close(gt.project_jacobian(flat, fx, fy), per_point, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gt.project_jacobian(points, float(fx), float(fy)), per_point.reshape(3, 5, 2, 3))
    # Per-point focal lengths broadcast like the points.
    twice = gt.project_jacobian(points, torch.full((3, 5), float(fx) * 2), torch.full((3, 5), float(fy) * 2))
    torch.testing.assert_close(twice, 2 * per_point.reshape(3, 5, 2, 3))


# ---------------------------------------------------------------- gradients


def gradcheck_inputs() -> dict[str, torch.Tensor]:
    """float64 inputs away from the branch switches (angle 0.3..2.5), plus a tiny angle."""
    rng = np.random.default_rng(13)
    xi = np.concatenate([rng.normal(size=(4, 3)), rotation_vectors(seed=13)[0, [1, 5, 6, 8]], rng.normal(size=(4, 1))],
                        axis=-1)
    return {
        "se3": torch.tensor(xi[:, :6]),
        "sim3": torch.tensor(xi),
        "poses": torch.tensor(g.se3_exp(xi[:, :6])),
        "similarities": torch.tensor(g.sim3_exp(xi)),
    }


@pytest.mark.parametrize("name", ["se3_exp", "se3_log", "sim3_exp", "sim3_log", "so3_log"])
def test_lie_gradcheck(name):
    inputs = gradcheck_inputs()
    argument = {"se3_exp": inputs["se3"], "se3_log": inputs["poses"], "sim3_exp": inputs["sim3"],
                "sim3_log": inputs["similarities"], "so3_log": inputs["poses"][:, :3, :3]}[name]
    assert torch.autograd.gradcheck(getattr(gt, name), (argument.clone().requires_grad_(),))


def test_camera_gradcheck():
    intrinsics, points = camera_and_points(torch.float64)
    camera = torch.tensor(intrinsics, requires_grad=True)
    vector = pinhole_vector(intrinsics, torch.float64).requires_grad_()
    points = points.clone().requires_grad_()
    uv = (torch.rand(3, 5, 2, dtype=torch.float64) * 40).requires_grad_()
    depth = (torch.rand(3, 5, dtype=torch.float64) + 0.5).requires_grad_()
    assert torch.autograd.gradcheck(lambda p, k: gt.project(p, k), (points, camera))
    assert torch.autograd.gradcheck(gt.backproject, (uv, depth, camera))
    assert torch.autograd.gradcheck(gt.backproject, (uv, depth, vector))
    assert torch.autograd.gradcheck(gt.backproject_inverse_depth, (uv, depth, vector))


def test_gradients_at_exactly_zero_are_the_generators():
    # d exp(xi^) / d xi_k at 0 is the k-th generator; the translation generators sit in the last column.
    # and log(exp(xi)) = xi makes the log's Jacobian at the identity the identity.
    for exp, log, dims in ((gt.se3_exp, gt.se3_log, 6), (gt.sim3_exp, gt.sim3_log, 7)):
        zero = torch.zeros(dims, dtype=torch.float64)
        generators = np.stack([twist_matrix(np.eye(dims)[k]) for k in range(dims)], axis=-1)
        np.testing.assert_allclose(torch.autograd.functional.jacobian(exp, zero).numpy(), generators, atol=1e-15)
        round_trip = torch.autograd.functional.jacobian(lambda xi: log(exp(xi)), zero)
        np.testing.assert_allclose(round_trip.numpy(), np.eye(dims), atol=1e-15)
    rot = torch.eye(3, dtype=torch.float64, requires_grad=True)
    gt.so3_log(rot).sum().backward()
    assert torch.isfinite(rot.grad).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_gradients_are_finite_over_mixed_batches(dtype):
    # A NaN from the unused branch of one element (zero angle, near pi) would poison a whole solver step.
    xi = as_tensor(sim3_tangents(seed=18), dtype).requires_grad_()
    outputs = [gt.sim3_exp(xi), gt.se3_exp(xi[..., :6]), gt.so3_exp(xi[..., 3:6]),
               gt.sim3_log(gt.sim3_exp(xi)), gt.se3_log(gt.se3_exp(xi[..., :6])), gt.so3_log(gt.so3_exp(xi[..., 3:6]))]
    for output in outputs:
        (gradient,) = torch.autograd.grad(output.sum(), xi)
        assert torch.isfinite(gradient).all()


# ---------------------------------------------------------------- Umeyama


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(14)
    source = rng.normal(size=(20, 3))
    transform = g.sim3_exp(np.array([0.5, -1.0, 2.0, 0.3, -0.7, 1.1, np.log(2.5)]))
    target = g.transform_points(transform, source)
    rotation, translation, scale = gt.umeyama_alignment(torch.tensor(source), torch.tensor(target), with_scale=True)
    np.testing.assert_allclose(scale.item(), 2.5, rtol=1e-12)
    np.testing.assert_allclose(scale.numpy() * rotation.numpy(), transform[:3, :3], atol=1e-12)
    np.testing.assert_allclose(translation.numpy(), transform[:3, 3], atol=1e-12)
    rotation, _, scale = gt.umeyama_alignment(torch.tensor(source), torch.tensor(target), with_scale=False)
    assert scale.item() == 1.0 and scale.shape == ()
    np.testing.assert_allclose(rotation.numpy(), transform[:3, :3] / 2.5, atol=1e-12)


def test_umeyama_never_returns_a_reflection():
    source = torch.tensor(np.random.default_rng(15).normal(size=(10, 3)))
    mirrored = source * torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)
    rotation, _, scale = gt.umeyama_alignment(source, mirrored, with_scale=True)
    np.testing.assert_allclose(torch.linalg.det(rotation).item(), 1.0)
    assert 0 < scale.item() < 1


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("with_scale", [True, False])
def test_umeyama_matches_reference(dtype, with_scale):
    rng = np.random.default_rng(16)
    source = rng.normal(size=(3, 12, 3))
    transforms = g.sim3_exp(rng.normal(size=(3, 7)))
    noise = 0.05 * rng.normal(size=source.shape)
    target = np.stack([g.transform_points(t, points) for t, points in zip(transforms, source)]) + noise
    source_t, target_t = as_tensor(source, dtype), as_tensor(target, dtype)
    rotation, translation, scale = gt.umeyama_alignment(source_t, target_t, with_scale)
    pairs = zip(reference_input(source_t), reference_input(target_t))
    rotations, translations, scales = zip(*(g.umeyama_alignment(s, t, with_scale) for s, t in pairs))
    assert_matches(rotation, np.stack(rotations), dtype)
    assert_matches(translation, np.stack(translations), dtype)
    assert_matches(scale, np.array(scales), dtype)


# ---------------------------------------------------------------- boundaries


@pytest.mark.parametrize(
    "call",
    [
        lambda: gt.skew(torch.zeros(4)),
        lambda: gt.so3_exp(torch.zeros(2, 4)),
        lambda: gt.so3_log(torch.eye(4)),
        lambda: gt.se3_exp(torch.zeros(7)),
        lambda: gt.se3_log(torch.eye(3)),
        lambda: gt.sim3_exp(torch.zeros(6)),
        lambda: gt.sim3_log(torch.eye(3)),
        lambda: gt.compose(torch.eye(4), torch.eye(3)),
        lambda: gt.compose(torch.eye(4).expand(2, 4, 4), torch.eye(4).expand(3, 4, 4)),
        lambda: gt.invert_se3(torch.eye(3)),
        lambda: gt.invert_sim3(torch.zeros(4)),
        lambda: gt.transform_points(torch.eye(4), torch.zeros(3)),
        lambda: gt.transform_points(torch.eye(4).expand(2, 4, 4), torch.zeros(3, 5, 3)),
        lambda: gt.project(torch.zeros(5, 2), torch.eye(3)),
        lambda: gt.project(torch.zeros(5, 3), torch.zeros(5, 3)),
        lambda: gt.project(torch.zeros(5, 3), torch.zeros(4, 4)),
        lambda: gt.project_jacobian(torch.zeros(5, 2), 1.0, 1.0),
        lambda: gt.project_jacobian(torch.zeros(5, 3), torch.ones(4), 1.0),
        lambda: gt.backproject(torch.zeros(5, 3), torch.ones(5), torch.eye(3)),
        lambda: gt.backproject(torch.zeros(5, 2), torch.ones(4), torch.eye(3)),
        lambda: gt.backproject_inverse_depth(torch.zeros(5, 2), torch.ones(5), torch.zeros(3)),
        lambda: gt.umeyama_alignment(torch.zeros(5, 2), torch.zeros(5, 2), True),
        lambda: gt.umeyama_alignment(torch.zeros(5, 3), torch.zeros(4, 3), True),
        lambda: gt.umeyama_alignment(torch.zeros(2, 3), torch.zeros(2, 3), True),
    ],
)
def test_wrong_shapes_are_rejected(call):
    with pytest.raises((AssertionError, ValueError), match="got shape"):
        call()


def test_integer_tensors_are_rejected():
    with pytest.raises(AssertionError, match="floating"):
        gt.se3_exp(torch.zeros(6, dtype=torch.int64))


def test_float32_stays_float32():
    xi = torch.rand(3, 7)
    k64 = torch.tensor(g.intrinsics_matrix(100.0, 110.0, 31.5, 23.5))  # float64 K: cast to the data's dtype
    pose, similarity = gt.se3_exp(xi[:, :6]), gt.sim3_exp(xi)
    points = torch.rand(3, 5, 3) + 1
    uv, depth = gt.project(points, k64)
    rotation, translation, scale = gt.umeyama_alignment(points, points + 1, True)
    outputs = [
        gt.skew(xi[:, :3]), gt.so3_exp(xi[:, :3]), gt.so3_log(pose[:, :3, :3]), pose, gt.se3_log(pose), similarity,
        gt.sim3_log(similarity), gt.compose(pose, similarity), gt.invert_se3(pose), gt.invert_sim3(similarity),
        gt.transform_points(pose, points), uv, depth, gt.project_jacobian(points, 100.0, 110.0),
        gt.backproject(uv, depth, k64), gt.backproject_inverse_depth(uv, 1 / depth, k64), rotation, translation, scale,
    ]
    assert [out.dtype for out in outputs] == [torch.float32] * len(outputs)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_matches_cpu():
    xi = torch.tensor(sim3_tangents(seed=17))
    intrinsics, points = camera_and_points(torch.float64)
    camera = torch.tensor(intrinsics)
    calls = [
        lambda device: gt.sim3_exp(xi.to(device)),
        lambda device: gt.sim3_log(gt.sim3_exp(xi.to(device))),
        lambda device: gt.se3_log(gt.se3_exp(xi[..., :6].to(device))),
        lambda device: gt.project(points.to(device), camera.to(device))[0],
        lambda device: gt.umeyama_alignment(points.to(device), points.to(device).flip(-1), True)[0],
    ]
    for call in calls:
        on_gpu = call("cuda")
        assert on_gpu.device.type == "cuda"
        torch.testing.assert_close(on_gpu.cpu(), call("cpu"), rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------- intrinsics attribute


def test_intrinsics_from_attrs_reads_the_frames_attribute():
    attrs = {"intrinsics": [[30.0, 0, 15.6], [0, 30.5, 11.35], [0, 0, 1]], "size": [24, 32]}
    k = g.intrinsics_from_attrs(attrs)
    assert k.dtype == np.float64 and k.shape == (3, 3)
    np.testing.assert_array_equal(k, attrs["intrinsics"])


@pytest.mark.parametrize(
    "attrs, message",
    [
        ({"size": [24, 32]}, r"'intrinsics' is missing \(present: \['size'\]\)"),
        ({"intrinsics": [[30.0, 0], [0, 30.5]]}, r"'intrinsics' must be a finite 3x3 matrix, got shape \(2, 2\)"),
        ({"intrinsics": [[30.0, 0, 1], [0, 1]]}, "'intrinsics' is not a 3x3 list of numbers"),
        ({"intrinsics": "K"}, "'intrinsics' is not a 3x3 list of numbers"),
        ({"intrinsics": None}, r"'intrinsics' must be a finite 3x3 matrix, got shape \(\)"),
        ({"intrinsics": [[30.0, 0, 1], [0, float("nan"), 1], [0, 0, 1]]}, "'intrinsics' must be a finite 3x3"),
        ({"intrinsics": [[30.0, 0.1, 1], [0, 30, 1], [0, 0, 1]]}, r"'intrinsics' must be \[\[fx, 0, cx\]"),
        ({"intrinsics": [[-30.0, 0, 1], [0, 30, 1], [0, 0, 1]]}, "with fx, fy > 0"),
        ({"intrinsics": [[30.0, 0, 1], [0, 30, 1], [0, 0, 2]]}, r"\[0, 0, 1\]\]"),
    ],
)
def test_intrinsics_from_attrs_rejects_bad_attributes(attrs, message):
    with pytest.raises(ValueError, match=message):
        g.intrinsics_from_attrs(attrs)
