"""The mapper on a small synthetic scene: a textured plane seen by a sideways-moving camera, a red mover in front."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ggd_flow.mapping.config import MappingConfig
from ggd_flow.mapping.mapper import LOG_COLUMNS, KeyframeView, Mapper
from ggd_flow.metrics.rendering import masked_psnr as psnr

H, W = 24, 32
FOCAL = 30.0
K = torch.tensor([[FOCAL, 0.0, (W - 1) / 2], [0.0, FOCAL, (H - 1) / 2], [0.0, 0.0, 1.0]])
PLANE_Z = 2.0
pytestmark = pytest.mark.usefixtures("one_torch_thread")
FAST = MappingConfig(iterations_per_keyframe=12, final_iterations=30, sample_stride=2, window=4)


def texture(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # world point on the plane -> [.., 3] colour
    return torch.stack([0.5 + 0.4 * torch.sin(3 * x), 0.5 + 0.4 * torch.cos(2 * y), 0.5 + 0.3 * torch.sin(2 * x + 3 * y)], dim=-1)


def camera(shift: float) -> torch.Tensor:  # [4, 4] camera-to-world, looking down +z
    pose = torch.eye(4)
    pose[0, 3] = shift
    return pose


def view(frame: int, shift: float, mover: bool = True) -> KeyframeView:
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    x = (u - K[0, 2]) / FOCAL * PLANE_Z + shift
    y = (v - K[1, 2]) / FOCAL * PLANE_Z
    rgb = texture(x, y)
    dynamic = torch.zeros((H, W), dtype=torch.bool)
    if mover:  # a red block crossing the image
        left = 4 + 5 * frame
        dynamic[8:16, left:left + 6] = True
        rgb[dynamic] = torch.tensor([1.0, 0.0, 0.0])
    return KeyframeView(frame, rgb, dynamic, torch.full((H, W), PLANE_Z), torch.randn(3, 4, 8), camera(shift))


def build(config: MappingConfig, shifts=(0.0, 0.1, 0.2, 0.3)) -> Mapper:
    mapper = Mapper(config, K, (H, W), feature_channels=8)
    for frame, shift in enumerate(shifts):
        mapper.add_keyframe(view(frame, shift))
    mapper.refine()
    return mapper


def static_psnr_of(mapper: Mapper, frame: int, shift: float) -> float:
    target = view(frame, shift, mover=False)
    rgb, _ = mapper.render_frame(frame, target.camera_to_world)
    return psnr(rgb, target.rgb, torch.ones((H, W), dtype=torch.bool))


def test_map_renders_an_unseen_view_and_logs_each_step():
    mapper = build(FAST)
    assert len(mapper.log) == 4 * FAST.iterations_per_keyframe + FAST.final_iterations
    assert all(len(row) == len(LOG_COLUMNS) for row in mapper.log)
    phases = [row[0] for row in mapper.log]
    assert phases.count("final") == FAST.final_iterations and phases[0] == "keyframe"
    # A frame between keyframes, without the mover: the plane behind it is rendered from the other views.
    assert static_psnr_of(mapper, 1, 0.15) > 24.0
    rgb, depth = mapper.render_frame(1, camera(0.15))
    assert rgb.shape == (H, W, 3) and depth.shape == (H, W)
    assert float(depth[4:-4, 4:-4].mean()) == pytest.approx(PLANE_Z, rel=0.05)
    uncertainty = mapper.uncertainty_map(torch.randn(3, 4, 8))
    assert uncertainty.shape == (H, W) and bool((uncertainty > 0).all())


def test_optimisation_improves_on_insertion():
    inserted_only = build(dataclasses.replace(FAST, iterations_per_keyframe=0, final_iterations=0))
    optimised = build(FAST)
    assert static_psnr_of(optimised, 1, 0.15) > static_psnr_of(inserted_only, 1, 0.15) + 2.0


@pytest.mark.parametrize("masks, knn_fill, red", [("gt", True, False), ("gt", False, False), ("none", False, True)])
def test_masks_keep_the_mover_out_of_insertion(masks, knn_fill, red):
    mapper = Mapper(dataclasses.replace(FAST, masks=masks, knn_fill=knn_fill, iterations_per_keyframe=0), K, (H, W), feature_channels=8)
    keyframe = view(0, 0.0)
    # The caller (the map stage) gives M = 0 when mapping.masks is none.
    mapper.add_keyframe(keyframe if masks != "none" else dataclasses.replace(keyframe, dynamic=torch.zeros_like(keyframe.dynamic)))
    rgb, _ = mapper.render_frame(0, camera(0.0))
    redness = (rgb[..., 0] - rgb[..., 1:].mean(-1))[keyframe.dynamic]
    plane = view(0, 0.0, mover=False).rgb[keyframe.dynamic]
    assert bool((redness > 0.6).any()) == red  # the plane's texture is never that red
    alpha = mapper._render(camera(0.0)).alpha[keyframe.dynamic]
    if masks != "none" and knn_fill:  # the hole is covered, with the colours of the plane around it
        assert float(alpha.min()) > 0.5 and float((rgb[keyframe.dynamic] - plane).abs().mean()) < 0.3
    elif masks != "none":  # a hole: nothing inserted under the mask (only the neighbours' edges reach in)
        assert float(alpha[torch.arange(len(alpha)) % 7 == 3].mean()) < 0.5


def test_uncertainty_rises_on_the_masked_pixels():
    config = dataclasses.replace(FAST, iterations_per_keyframe=20, final_iterations=60, lr_uncertainty=0.01)
    mapper = Mapper(config, K, (H, W), feature_channels=8)
    torch.manual_seed(0)
    features = torch.randn(3, 4, 8)
    for frame, shift in enumerate((0.0, 0.1, 0.2)):
        keyframe = view(frame, shift)
        patch_dynamic = torch.zeros((H, W), dtype=torch.bool)
        patch_dynamic[8:16, 8:16] = True  # the same patches every time, so the MLP can tell them by their features
        rgb = keyframe.rgb.clone()
        rgb[patch_dynamic] = torch.tensor([1.0, 0.0, 0.0]) if frame % 2 else torch.tensor([0.0, 0.0, 1.0])
        mapper.add_keyframe(dataclasses.replace(keyframe, rgb=rgb, dynamic=patch_dynamic, features=features))
    mapper.refine()
    uncertainty = mapper.uncertainty_map(features)
    assert float(uncertainty[10:14, 10:14].mean()) > 2.0 * float(uncertainty[:, 24:].mean())


def test_psnr_counts_only_masked_pixels():
    a = torch.zeros((2, 2, 3))
    b = a.clone()
    b[0, 0] = 1.0
    mask = torch.tensor([[False, True], [True, True]])
    assert psnr(a, b, mask) == float("inf") and psnr(a, b, torch.ones_like(mask)) == pytest.approx(-10 * np.log10(0.25))
    assert np.isnan(psnr(a, b, torch.zeros_like(mask)))


def test_keyframe_of_the_wrong_size_is_refused():
    mapper = Mapper(FAST, K, (H, W), feature_channels=8)
    keyframe = view(0, 0.0)
    with pytest.raises(AssertionError, match="keyframe rgb"):
        mapper.add_keyframe(dataclasses.replace(keyframe, rgb=keyframe.rgb[:-1]))


@pytest.mark.parametrize("placeholder", [False, True])
def test_fill_gives_way_to_the_real_surface_once_seen(placeholder):
    config = dataclasses.replace(FAST, iterations_per_keyframe=0, final_iterations=0, fill_placeholder=placeholder)
    mapper = Mapper(config, K, (H, W), feature_channels=8)
    mapper.add_keyframe(view(0, 0.0))  # the mover hides columns 4-9: filled from its static neighbours
    fills = int(mapper.is_fill.sum())
    assert fills > 0 and len(mapper.is_fill) == len(mapper.gaussians)
    mapper.add_keyframe(view(1, 0.0, mover=False))  # same pose, the mover gone: the plane behind it is seen
    assert len(mapper.is_fill) == len(mapper.gaussians)
    real = mapper.gaussians.means[~mapper.is_fill]
    column, row = (real[:, 0] / PLANE_Z * FOCAL + K[0, 2]).round(), (real[:, 1] / PLANE_Z * FOCAL + K[1, 2]).round()
    behind_the_mover = (column >= 4) & (column <= 9) & (row >= 8) & (row <= 15)
    if placeholder:  # the fill no longer counts as observed: real Gaussians replace it
        assert int(mapper.is_fill.sum()) < fills and int(behind_the_mover.sum()) > 0
    else:  # the paper's fill stays and blocks insertion there
        assert int(mapper.is_fill.sum()) == fills and int(behind_the_mover.sum()) == 0
