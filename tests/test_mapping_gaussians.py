"""Insertion, the static KD-tree occlusion fill, the keyframe depth upsampling and the uncertainty MLP."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ggd_flow.geometry_torch import project, transform_points
from ggd_flow.mapping.config import MappingConfig
from ggd_flow.mapping.gaussians import (
    GaussianMap,
    footprint_sigma,
    insertion_gaussians,
    knn_fill_gaussians,
    new_gaussians,
    stratified_pixels,
)
from ggd_flow.mapping.inputs import upsample_keyframe_depth
from ggd_flow.mapping.uncertainty import UncertaintyMLP, patch_to_pixels
from ggd_flow.errors import CatalogError

H, W = 24, 32
K = torch.tensor([[30.0, 0.0, 15.5], [0.0, 30.0, 11.5], [0.0, 0.0, 1.0]])


def pose() -> torch.Tensor:  # [4, 4] camera-to-world: a shift and a small rotation
    angle = 0.2
    out = torch.eye(4)
    out[:3, :3] = torch.tensor([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]], dtype=torch.float32)
    out[:3, 3] = torch.tensor([0.3, -0.1, 0.5])
    return out


def scene(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """rgb [H, W, 3], depth [H, W] (slanted plane), dynamic [H, W] (a block)."""
    rng = np.random.default_rng(seed)
    rgb = torch.from_numpy(rng.random((H, W, 3))).float()
    depth = (2.0 + 0.02 * torch.arange(W, dtype=torch.float32))[None].expand(H, W).clone()
    dynamic = torch.zeros((H, W), dtype=torch.bool)
    dynamic[6:14, 10:20] = True
    return rgb, depth, dynamic


def generator(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_stratified_pixels_one_candidate_per_block():
    candidates = torch.zeros((H, W), dtype=torch.bool)
    candidates[:, ::3] = True
    candidates[20:, :] = False  # the blocks of the last rows have none
    pixels = stratified_pixels(candidates, 4, generator())
    assert pixels.dtype == torch.long and pixels.shape[1] == 2
    assert bool(candidates[pixels[:, 0], pixels[:, 1]].all())
    blocks = {(int(r) // 4, int(c) // 4) for r, c in pixels}
    assert len(blocks) == len(pixels) == 5 * 8  # every block with a candidate, once
    # Uniform among a block's candidates: over seeds, the first block picks each of its 8 candidates.
    firsts = {tuple(stratified_pixels(candidates, 4, generator(seed))[0].tolist()) for seed in range(60)}
    assert firsts == {(r, c) for r in range(4) for c in (0, 3)}
    assert stratified_pixels(torch.zeros((5, 7), dtype=torch.bool), 4, generator()).shape == (0, 2)  # sizes not multiples of the stride


def test_insertion_back_projects_static_new_pixels():
    rgb, depth, dynamic = scene()
    newly = torch.ones((H, W), dtype=torch.bool)
    newly[:, :8] = False  # already in the map
    depth[0, :] = 0.0  # unknown depth
    camera_to_world = pose()
    gaussians, pixels = insertion_gaussians(rgb, depth, ~dynamic, newly, camera_to_world, K, stride=2, scale_factor=0.5,
                                            opacity=0.5, generator=generator())
    rows, cols = pixels[:, 0], pixels[:, 1]
    assert len(gaussians) == len(pixels) > 0
    assert bool((~dynamic[rows, cols]).all() and newly[rows, cols].all() and (rows > 0).all())
    camera_points = transform_points(torch.linalg.inv(camera_to_world), gaussians.means)
    assert torch.allclose(camera_points[:, 2], depth[rows, cols], atol=1e-4)
    uv, _ = project(camera_points, K)
    assert torch.allclose(uv, torch.stack([cols, rows], 1).float(), atol=1e-3)  # pixel centres at integers
    assert torch.allclose(gaussians.colors, rgb[rows, cols]) and torch.allclose(gaussians.opacities(), torch.full((len(pixels),), 0.5))
    assert torch.allclose(gaussians.scales(), (0.5 * 2 * depth[rows, cols] / 30.0)[:, None].expand(-1, 3), rtol=1e-5)
    assert torch.allclose(gaussians.quats, torch.tensor([1.0, 0, 0, 0]).expand(len(pixels), 4))


def test_footprint_sigma_projects_to_the_same_pixels_at_every_depth():
    depth = torch.tensor([0.5, 2.0, 8.0])
    assert torch.allclose(footprint_sigma(depth, 300.0, 4, 0.5) * 300.0 / depth, torch.full((3,), 2.0))


def fill(rgb, depth, dynamic, seed=0):
    return knn_fill_gaussians(rgb, depth, ~dynamic, torch.ones((H, W), dtype=torch.bool), torch.eye(4), K, k=10, stride=2,
                              scale_factor=0.5, fill_scale=1.5, opacity=0.8, generator=generator(seed))


def test_knn_fill_takes_depth_and_colour_from_static_neighbours_only():
    rgb, depth, dynamic = scene()
    filled = fill(rgb, depth, dynamic)
    assert len(filled) == 4 * 5  # one per 2x2 block of the 8x10 dynamic region
    camera_points = filled.means  # identity pose
    uv = project(camera_points, K)[0].round().long()
    assert bool(dynamic[uv[:, 1], uv[:, 0]].all())  # placed on the hole's pixels
    static_colours = rgb[~dynamic]
    # Each colour is a static pixel's colour near the hole (within the 10 nearest static samples).
    distances = torch.cdist(filled.colors, static_colours).min(dim=1).values
    assert bool((distances < 1e-6).all())
    assert torch.allclose(filled.opacities(), torch.full((len(filled),), 0.8))
    # Depth from a neighbour on the slanted plane: within the columns near the hole (10 samples ~ 3 blocks away).
    donor_depth = camera_points[:, 2]
    assert bool(((donor_depth > 2.0 + 0.02 * 5) & (donor_depth < 2.0 + 0.02 * 25)).all())
    assert torch.allclose(filled.scales()[:, 0], 1.5 * 0.5 * 2 * donor_depth / 30.0, rtol=1e-5)


def test_knn_fill_ignores_what_is_under_the_mask():
    rgb, depth, dynamic = scene()
    before = fill(rgb, depth, dynamic)
    rgb[dynamic] = 0.0
    depth[dynamic] = 50.0  # the mover's depth and colour
    after = fill(rgb, depth, dynamic)
    for a, b in zip(before.tensors(), after.tensors()):
        assert torch.equal(a, b)


def test_knn_fill_without_holes_or_donors_is_empty():
    rgb, depth, dynamic = scene()
    assert len(fill(rgb, depth, torch.zeros_like(dynamic))) == 0
    assert len(fill(rgb, depth, torch.ones_like(dynamic))) == 0


def test_gaussian_map_checks_shapes_and_concatenates():
    gaussians = new_gaussians(torch.zeros(3, 3), torch.full((3, 3), 0.5), torch.ones(3), 0.5)
    both = gaussians.concatenate(GaussianMap.empty()).concatenate(gaussians)
    assert len(both) == 6 and not both.means.requires_grad
    assert len(both.select(torch.tensor([True, False] * 3))) == 3
    with pytest.raises(AssertionError, match="log_scales"):
        GaussianMap(torch.zeros(2, 3), torch.zeros(3, 3), torch.zeros(2, 4), torch.zeros(2), torch.zeros(2, 3))
    with pytest.raises(AssertionError, match="opacity"):
        new_gaussians(torch.zeros(1, 3), torch.zeros(1, 3), torch.ones(1), 1.0)


def test_ply_arrays_of_saturated_opacities_write_and_read_back(tmp_path):
    from ggd_flow.mapping.ply import read_gaussian_ply, write_gaussian_ply

    gaussians = new_gaussians(torch.zeros(3, 3), torch.full((3, 3), 0.5), torch.full((3,), 0.01), 0.5)
    gaussians.opacity_logits = torch.tensor([40.0, -40.0, 0.0])  # float32 sigmoid: exactly 1 and 0
    write_gaussian_ply(tmp_path / "g.ply", **{name: value.numpy() for name, value in gaussians.ply_arrays().items()})
    opacities = read_gaussian_ply(tmp_path / "g.ply")["opacities"]
    assert opacities[0] > 1 - 1e-6 and opacities[1] < 1e-6 and opacities[2] == pytest.approx(0.5)


def test_upsampled_keyframe_depth_matches_the_grid_and_drops_unobserved():
    stride, rows, cols = 8, 3, 4
    inverse = np.full((rows, cols), 0.5, np.float32)
    inverse[:, 2:] = 0.25
    confidence = np.ones((rows, cols), np.float32)
    confidence[0, 0] = 0.0
    depth = upsample_keyframe_depth(inverse, confidence, (rows * stride, cols * stride))
    assert depth.shape == (24, 32) and depth.dtype == np.float32
    # Grid sample j sits at pixel 8 j + 3.5: pixel 12 lies between samples 1 and 2, pixel 4 between 0 and 1.
    assert depth[12, 4] == pytest.approx(2.0) and depth[12, 0] == pytest.approx(2.0) and depth[12, 31] == pytest.approx(4.0)
    assert depth[0, 0] == 0.0 and depth[4, 4] == 0.0 and depth[4, 12] > 0  # only the unobserved sample's neighbourhood
    between = depth[12, 15]  # 3.5/8 of the way from inverse depth 0.5 to 0.25: interpolated in inverse depth
    assert between == pytest.approx(1.0 / (0.5 - 0.25 * 3.5 / 8), rel=1e-5)


def test_uncertainty_mlp_starts_at_one_and_stays_above_its_floor():
    torch.manual_seed(0)
    model = UncertaintyMLP(channels=8, hidden=16, floor=0.1)
    features = torch.randn(2, 3, 4, 8)
    assert torch.allclose(model(features), torch.ones(2, 3, 4))
    with torch.no_grad():
        model.layers[-1].bias.fill_(-50.0)
    assert bool((model(features) >= 0.1).all())
    pixels = patch_to_pixels(torch.ones(2, 3, 4) * 2.0, (42, 56))
    assert pixels.shape == (2, 1, 42, 56) and torch.allclose(pixels, torch.full_like(pixels, 2.0))
    with pytest.raises(AssertionError, match="features"):
        model(torch.randn(3, 4, 8))


def test_uncertainty_mlp_gradcheck():
    torch.manual_seed(0)
    model = UncertaintyMLP(channels=3, hidden=4).double()
    torch.nn.init.normal_(model.layers[-1].weight)
    features = torch.randn(1, 2, 2, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda f: patch_to_pixels(model(f), (5, 6)), (features,))


@pytest.mark.parametrize("key, value, message", [
    ("masks", "sam", "mapping.masks is 'sam'"),
    ("sample_stride", 0, "sample_stride is 0; it must be at least 1"),
    ("init_opacity", 1.0, "init_opacity is 1.0; use a number in \\(0, 1\\)"),
    ("uncertainty", "yes", "mapping.uncertainty is 'yes'; use true or false"),
    ("lr_means", -1.0, "lr_means is -1.0; it must be a finite number >= 0"),
    ("iterations_per_keyframe", 2.5, "iterations_per_keyframe is 2.5; it must be a whole number"),
])
def test_config_refuses_bad_values(key, value, message):
    with pytest.raises(CatalogError, match=message):
        MappingConfig(**{key: value})
    with pytest.raises(CatalogError, match="unknown"):
        MappingConfig.from_params({"lr_mean": 0.1})
