"""The CPU Gaussian rasteriser (ggd_flow.mapping): projection against gsplat 1.5.3's pure-torch
reference (a test-only dependency, skipped when absent), the tiled compositor against the per-pixel
reference written from the rules, gradcheck in float64, conventions and argument checks."""

from __future__ import annotations

import math

import pytest
import torch

from ggd_flow.geometry_torch import invert_se3, project, se3_exp
from ggd_flow.mapping.projection import gsplat_intrinsics, project_gaussians
from ggd_flow.mapping.rasterize import (
    composite_reference,
    composite_tiled,
    rasterize,
    rasterize_reference,
    render,
)

DTYPES = [torch.float64, torch.float32]
# Hundreds of small ops per render: on a shared 2-core machine a second thread mostly waits (20x slower here).
pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _intrinsics(width: int, height: int, dtype: torch.dtype) -> torch.Tensor:
    f = 0.8 * width
    return torch.tensor([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]], dtype=dtype)


def _scene(
    n: int, width: int, height: int, dtype: torch.dtype, seed: int, size: float = 0.5, margin: float = 10.0,
    depth: tuple[float, float] = (1.0, 5.0),
) -> dict:
    """Random Gaussians in front of a random camera (some beyond the image borders), as leaf tensors."""
    g = torch.Generator().manual_seed(seed)
    k = _intrinsics(width, height, dtype)
    camera_to_world = se3_exp(torch.randn(6, generator=g, dtype=torch.float64) * 0.2)
    z = torch.rand(n, generator=g, dtype=dtype) * (depth[1] - depth[0]) + depth[0]
    u = torch.rand(n, generator=g, dtype=dtype) * (width + 2 * margin) - margin
    v = torch.rand(n, generator=g, dtype=dtype) * (height + 2 * margin) - margin
    camera = torch.stack([(u - k[0, 2]) / k[0, 0] * z, (v - k[1, 2]) / k[1, 1] * z, z], -1)
    means = camera @ camera_to_world[:3, :3].T.to(dtype) + camera_to_world[:3, 3].to(dtype)
    scales = torch.exp(torch.randn(n, 3, generator=g, dtype=dtype) * 0.5) * size * z[:, None] / 4 * 30 / k[0, 0]
    opacities = torch.rand(n, generator=g, dtype=dtype) * 0.97 + 0.02
    opacities[: max(1, n // 20)] = 0.9995  # above the 0.999 cap
    scene = {
        "means": means,
        "quats": torch.randn(n, 4, generator=g, dtype=dtype),
        "scales": scales,
        "opacities": opacities,
        "colors": torch.rand(n, 3, generator=g, dtype=dtype),
        "background": torch.rand(3, generator=g, dtype=dtype),
    }
    for value in scene.values():
        value.requires_grad_()
    return scene | {"camera_to_world": camera_to_world, "K": k, "width": width, "height": height}


def _call(fn, scene: dict, **kwargs):
    return fn(
        scene["means"], scene["quats"], scene["scales"], scene["opacities"], scene["colors"], scene["camera_to_world"],
        scene["K"], scene["width"], scene["height"], scene["background"], **kwargs,
    )


def _loss(render_out, seed: int = 5):
    """A random linear functional of all three outputs, so every gradient path is exercised."""
    g = torch.Generator().manual_seed(seed)
    rgb, depth, alpha = render_out
    weights = [torch.randn(t.shape, generator=g, dtype=t.dtype) for t in (rgb, depth, alpha)]
    return sum((t * w).sum() for t, w in zip((rgb, depth, alpha), weights))


LEAVES = ["means", "quats", "scales", "opacities", "colors", "background"]


# --- projection against gsplat's pure-torch reference --------------------------------------------


@pytest.mark.parametrize("dtype", DTYPES)
def test_projection_matches_gsplat_reference(dtype):
    torch_impl = pytest.importorskip("gsplat.cuda._torch_impl")
    width, height, n = 64, 48, 400
    scene = _scene(n, width, height, dtype, seed=1, margin=40.0, depth=(-0.5, 6.0))  # some behind, some far outside
    world_to_camera = invert_se3(scene["camera_to_world"]).to(dtype).requires_grad_()
    k = scene["K"]
    ours = project_gaussians(
        scene["means"], scene["quats"], scene["scales"], None, k, width, height, world_to_camera=world_to_camera
    )
    covars, _ = torch_impl._quat_scale_to_covar_preci(scene["quats"], scene["scales"], compute_preci=False)
    radii, means2d, depths, conics, _ = torch_impl._fully_fused_projection(
        scene["means"], covars, world_to_camera[None], gsplat_intrinsics(k)[None], width, height
    )
    radii, means2d, depths, conics = radii[0], means2d[0], depths[0], conics[0]
    assert ours.radii.shape == radii.shape == (n, 2) and ours.radii.dtype == torch.int32
    assert torch.equal(ours.radii, radii)
    valid = (radii > 0).all(-1)
    assert 0.3 * n < valid.sum() < n  # culling and keeping both exercised
    tol = {"rtol": 1e-10, "atol": 1e-10} if dtype == torch.float64 else {"rtol": 2e-5, "atol": 2e-4}
    torch.testing.assert_close(ours.means2d[valid] + 0.5, means2d[valid], **tol)  # pixel centres: +0.5 in gsplat
    torch.testing.assert_close(ours.depths, depths, **tol)
    torch.testing.assert_close(ours.conics[valid], conics[valid], **tol)

    g = torch.Generator().manual_seed(2)
    weights = [torch.randn(t[valid].shape, generator=g, dtype=dtype) for t in (means2d, depths, conics)]
    leaves = [scene["means"], scene["quats"], scene["scales"], world_to_camera]

    def grads(outputs):
        loss = sum((t[valid] * w).sum() for t, w in zip(outputs, weights))
        return torch.autograd.grad(loss, leaves)

    for ours_grad, ref_grad in zip(grads(ours[:3]), grads((means2d, depths, conics))):
        scale = ref_grad.abs().max()
        torch.testing.assert_close(ours_grad / scale, ref_grad / scale, **tol)


def test_projection_camera_to_world_equals_world_to_camera():
    scene = _scene(50, 32, 24, torch.float64, seed=3)
    args = (scene["means"], scene["quats"], scene["scales"])
    a = project_gaussians(*args, scene["camera_to_world"], scene["K"], 32, 24)
    b = project_gaussians(*args, None, scene["K"], 32, 24, world_to_camera=invert_se3(scene["camera_to_world"]))
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y)


def test_projection_follows_the_project_pixel_frame_and_rotation_matrices():
    """means2d is ggd_flow.geometry_torch.project of the camera-frame mean; [N, 3, 3] rotations are accepted."""
    scene = _scene(30, 40, 30, torch.float64, seed=4)
    proj = project_gaussians(scene["means"], scene["quats"], scene["scales"], scene["camera_to_world"], scene["K"], 40, 30)
    camera = invert_se3(scene["camera_to_world"])
    points = scene["means"] @ camera[:3, :3].T + camera[:3, 3]
    uv, z = project(points, scene["K"])
    torch.testing.assert_close(proj.means2d, uv)
    torch.testing.assert_close(proj.depths, z)
    q = scene["quats"] / scene["quats"].norm(dim=-1, keepdim=True)
    w, x, y, zq = q.unbind(-1)
    rotations = torch.stack(  # (w, x, y, z) -> R, written out independently of the module
        [
            torch.stack([w * w + x * x - y * y - zq * zq, 2 * (x * y - w * zq), 2 * (x * zq + w * y)], -1),
            torch.stack([2 * (x * y + w * zq), w * w - x * x + y * y - zq * zq, 2 * (y * zq - w * x)], -1),
            torch.stack([2 * (x * zq - w * y), 2 * (y * zq + w * x), w * w - x * x - y * y + zq * zq], -1),
        ],
        -2,
    )
    with_matrices = project_gaussians(scene["means"], rotations, scene["scales"], scene["camera_to_world"], scene["K"], 40, 30)
    torch.testing.assert_close(with_matrices.conics, proj.conics)
    assert torch.equal(with_matrices.radii, proj.radii)


def test_opacity_aware_radii():
    """With opacities, the box is min(3.33, sqrt(2 ln(255 o))) marginal sigmas (gsplat's CUDA kernel); o < 1/255 is culled."""
    scene = _scene(200, 48, 36, torch.float64, seed=5)
    args = (scene["means"], scene["quats"], scene["scales"], scene["camera_to_world"], scene["K"], 48, 36)
    opacities = scene["opacities"].detach().clone()
    opacities[:10] = 1 / 300
    plain = project_gaussians(*args)
    aware = project_gaussians(*args, opacities=opacities)
    assert (aware.radii[:10] == 0).all()
    assert (aware.radii <= plain.radii).all() and (aware.radii < plain.radii).any()
    keep = (aware.radii > 0).all(-1)
    c00 = 1 / (plain.conics[:, 0] - plain.conics[:, 1] ** 2 / plain.conics[:, 2])  # Sigma_2D[0, 0] from the conic
    extent = torch.clamp(torch.sqrt(2 * torch.log(opacities * 255)), max=3.33)
    torch.testing.assert_close(aware.radii[keep, 0].double(), torch.ceil(extent * c00.sqrt())[keep])


# --- compositing: tiled against the per-pixel reference -------------------------------------------


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize(
    "tiling", [{}, {"tile_size": 4, "chunk": 3, "block_elements": 100}, {"tile_size": 16, "chunk": 7, "block_elements": 1}]
)
def test_tiled_matches_reference(dtype, tiling):
    scene = _scene(200, 37, 29, dtype, seed=11)
    reference = _call(rasterize_reference, scene)
    tiled = _call(rasterize, scene, **tiling)
    transmittance = 1 - reference.alpha.detach()
    assert (transmittance < 1e-3).double().mean() > 0.2  # many pixels stop at the 1e-4 transmittance rule
    atol = 1e-12 if dtype == torch.float64 else 1e-5
    for ours, ref in zip(tiled, reference):
        assert ours.shape == ref.shape and ours.dtype == dtype
        torch.testing.assert_close(ours, ref, rtol=0, atol=atol * max(1.0, ref.abs().max().item()))
    leaves = [scene[name] for name in LEAVES]
    for name, ours, ref in zip(LEAVES, torch.autograd.grad(_loss(tiled), leaves), torch.autograd.grad(_loss(reference), leaves)):
        scale = ref.abs().max()
        tol = 1e-10 if dtype == torch.float64 else 1e-4 if name != "background" else 2e-3  # T = 1 - sum w near 1e-4
        torch.testing.assert_close(ours / scale, ref / scale, rtol=0, atol=tol, msg=f"gradient of {name}")


def test_expected_depth_and_composite_functions():
    scene = _scene(120, 24, 20, torch.float64, seed=12)
    accumulated = _call(rasterize, scene)
    expected = _call(rasterize, scene, depth_mode="ED")
    reference = _call(rasterize_reference, scene, depth_mode="ED")
    torch.testing.assert_close(expected.depth, accumulated.depth / accumulated.alpha.clamp(min=1e-10))
    torch.testing.assert_close(expected.depth, reference.depth)
    proj = project_gaussians(
        scene["means"], scene["quats"], scene["scales"], scene["camera_to_world"], scene["K"], 24, 20,
        opacities=scene["opacities"],
    )
    a = composite_tiled(proj, scene["opacities"], scene["colors"], 24, 20)
    b = composite_reference(proj, scene["opacities"], scene["colors"], 24, 20)
    for x, y in zip(a, b):
        torch.testing.assert_close(x, y)


def test_transparent_gaussians_without_opacity_culling():
    """A projection made without opacities keeps o = 0 Gaussians; they are skipped, with finite gradients."""
    scene = _scene(60, 20, 16, torch.float64, seed=15)
    opacities = scene["opacities"].detach().clone()
    opacities[::3] = 0.0
    opacities.requires_grad_()
    proj = project_gaussians(scene["means"], scene["quats"], scene["scales"], scene["camera_to_world"], scene["K"], 20, 16)
    tiled = composite_tiled(proj, opacities, scene["colors"], 20, 16, scene["background"])
    reference = composite_reference(proj, opacities, scene["colors"], 20, 16, scene["background"])
    for x, y in zip(tiled, reference):
        torch.testing.assert_close(x, y)
    grads = torch.autograd.grad(_loss(tiled), [scene["means"], opacities])
    assert all(torch.isfinite(g).all() for g in grads)
    torch.testing.assert_close(grads[1], torch.autograd.grad(_loss(reference), opacities)[0])


def test_pixel_centres_and_depth_of_one_gaussian():
    """A round Gaussian centred on pixel (row 5, column 7), the project's integer pixel centre, peaks
    there with symmetric neighbours; alpha = o there and depth D = o z, ED = z."""
    k = _intrinsics(16, 12, torch.float64)
    z = 3.0
    centre = torch.tensor([[(7 - k[0, 2]) / k[0, 0] * z, (5 - k[1, 2]) / k[1, 1] * z, z]], dtype=torch.float64)
    scale = torch.full((1, 3), 1.5 * z / k[0, 0].item(), dtype=torch.float64)
    quat = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    opacity = torch.tensor([0.8], dtype=torch.float64)
    color = torch.tensor([[0.2, 0.5, 1.0]], dtype=torch.float64)
    out = rasterize(centre, quat, scale, opacity, color, torch.eye(4, dtype=torch.float64), k, 16, 12)
    assert divmod(int(out.alpha.argmax()), 16) == (5, 7)
    torch.testing.assert_close(out.alpha[5, 7], torch.tensor(0.8, dtype=torch.float64))
    torch.testing.assert_close(out.alpha[5, 6], out.alpha[5, 8])
    torch.testing.assert_close(out.alpha[4, 7], out.alpha[6, 7])
    torch.testing.assert_close(out.depth[5, 7], torch.tensor(0.8 * z, dtype=torch.float64))
    torch.testing.assert_close(out.rgb[5, 7], 0.8 * color[0])
    ed = rasterize(centre, quat, scale, opacity, color, torch.eye(4, dtype=torch.float64), k, 16, 12, depth_mode="ED")
    torch.testing.assert_close(ed.depth[out.alpha > 0], torch.full_like(ed.depth[out.alpha > 0], z))


def test_near_far_and_empty_views():
    scene = _scene(40, 20, 16, torch.float64, seed=13, depth=(2.0, 3.0))
    near = _call(rasterize, scene, near=3.5)  # everything in front of the near plane: culled
    assert torch.equal(near.alpha, torch.zeros(16, 20, dtype=torch.float64))
    torch.testing.assert_close(near.rgb, scene["background"].expand(16, 20, 3))
    assert torch.equal(near.depth, torch.zeros(16, 20, dtype=torch.float64))
    near.rgb.sum().backward()  # still differentiable (in the background)
    torch.testing.assert_close(scene["background"].grad, torch.full((3,), 320.0, dtype=torch.float64))
    far = _call(rasterize, scene, far=1.5)
    assert torch.equal(far.alpha, near.alpha)
    some = _call(rasterize, scene, near=2.5)
    reference = _call(rasterize_reference, scene, near=2.5)
    assert 0 < some.alpha.sum() < _call(rasterize, scene).alpha.sum()
    torch.testing.assert_close(some.rgb, reference.rgb)


def test_render_dispatch_on_cpu():
    scene = _scene(60, 24, 18, torch.float32, seed=14)
    auto = _call(render, scene)
    torch_backend = _call(render, scene, backend="torch")
    direct = _call(rasterize, scene)
    for x, y, z in zip(auto, torch_backend, direct):
        assert torch.equal(x, y) and torch.equal(x, z)
    with pytest.raises(AssertionError, match="backend"):
        _call(render, scene, backend="cuda")


# --- gradcheck -----------------------------------------------------------------------------------


@pytest.mark.parametrize("fn", [rasterize, rasterize_reference])
def test_gradcheck_tiny_scene(fn):
    scene = _scene(4, 8, 8, torch.float64, seed=21, size=1.2, margin=0.0, depth=(2.0, 3.0))
    with torch.no_grad():
        scene["opacities"].copy_(torch.tensor([0.9, 0.6, 0.75, 0.5], dtype=torch.float64))
    pose = scene["camera_to_world"].clone().requires_grad_()
    kwargs = {"chunk": 2} if fn is rasterize else {}  # one tile, two chunks

    def run(means, quats, scales, opacities, colors, background, camera_to_world):
        out = fn(means, quats, scales, opacities, colors, camera_to_world, scene["K"], 8, 8, background, **kwargs)
        return out.rgb, out.depth, out.alpha

    inputs = tuple(scene[name] for name in LEAVES) + (pose,)
    assert run(*inputs)[2].min() > 1e-3  # every pixel sees the Gaussians
    assert torch.autograd.gradcheck(run, inputs, eps=1e-6, atol=1e-6, rtol=1e-4)


# --- argument checks -----------------------------------------------------------------------------


def test_wrong_shapes_and_dtypes_are_refused():
    scene = _scene(5, 8, 8, torch.float32, seed=31)
    good = {name: scene[name].detach() for name in LEAVES}

    def call(**changes):
        args = good | changes
        return rasterize(
            args["means"], args["quats"], args["scales"], args["opacities"], args["colors"],
            changes.get("camera_to_world", scene["camera_to_world"]), changes.get("K", scene["K"]),
            changes.get("width", 8), changes.get("height", 8), args["background"],
        )

    call()
    bad = {
        "means": good["means"][:, :2],
        "quats": good["quats"][:, :3],
        "scales": good["scales"][:4],
        "opacities": good["opacities"][:, None],
        "colors": torch.rand(5, 4),
        "background": torch.rand(4),
        "camera_to_world": torch.eye(3),
        "K": torch.eye(4),
        "width": 0,
        "height": 8.0,
    }
    for name, value in bad.items():
        with pytest.raises(AssertionError):
            call(**{name: value})
    with pytest.raises(AssertionError, match="dtype"):
        call(scales=good["scales"].double())
    with pytest.raises(AssertionError, match="exactly one"):
        project_gaussians(good["means"], good["quats"], good["scales"], None, scene["K"], 8, 8)
    with pytest.raises(AssertionError, match="exactly one"):
        project_gaussians(
            good["means"], good["quats"], good["scales"], scene["camera_to_world"], scene["K"], 8, 8,
            world_to_camera=scene["camera_to_world"],
        )
    with pytest.raises(AssertionError, match="depth_mode"):
        rasterize(
            good["means"], good["quats"], good["scales"], good["opacities"], good["colors"], scene["camera_to_world"],
            scene["K"], 8, 8, depth_mode="Z",  # type: ignore[arg-type]
        )


def test_float32_and_float64_agree():
    double = _scene(150, 30, 22, torch.float64, seed=41)
    single = {key: value.detach().float() if isinstance(value, torch.Tensor) else value for key, value in double.items()}
    a, b = _call(rasterize, single), _call(rasterize, double)
    for x, y in zip(a, b):
        assert x.dtype == torch.float32 and y.dtype == torch.float64
        torch.testing.assert_close(x.double(), y, rtol=0, atol=1e-4 * max(1.0, y.abs().max().item()))


def test_gsplat_intrinsics_shift():
    k = _intrinsics(10, 8, torch.float64)
    shifted = gsplat_intrinsics(k)
    torch.testing.assert_close(shifted - k, torch.tensor([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0.0]], dtype=torch.float64))
    assert math.isclose(float(k[0, 2]), 4.5)
