"""Depth Anything V2 (Yang et al., 2024): the project's DINOv2 encoder plus a DPT head, in the official layout.

The module tree gives the official checkpoints' keys, order and shapes (``depth_anything_v2_vit{s,b,l}.pth`` and the
metric ``depth_anything_v2_metric_{hypersim,vkitti}_vit{s,b,l}.pth``), so they load with ``strict=True``:

* ``pretrained.*``: :class:`~ggd_flow.features.dinov2.DinoVisionTransformer` (ViT-S/B/L 14, no registers), the
  same encoder the features stage runs; the head reads the normed tokens of four of its blocks;
* ``depth_head.projects.{0..3}`` (1x1 convolutions to ``out_channels``), ``depth_head.resize_layers.{0,1,3}``
  (4x and 2x transposed convolutions, a stride-2 convolution; index 2 keeps the patch grid and has no weights),
* ``depth_head.scratch.layer{1..4}_rn`` (3x3 to ``features`` channels, no bias), ``scratch.refinenet{1..4}``
  (RefineNet fusion: ``out_conv``, ``resConfUnit1``, ``resConfUnit2``; the coarsest one has nothing to fuse, so
  its ``resConfUnit1`` is kept for the layout and never runs), ``scratch.output_conv1`` and
  ``scratch.output_conv2.{0,2}``.

The relative and the metric checkpoints share this layout; only the last activation differs: ReLU (relative:
affine-invariant inverse depth, larger = nearer) or a sigmoid scaled by ``max_depth`` (metric: metres).
Preprocessing is the official ``image2tensor``: see :func:`depth_input_size` and :func:`frames_to_depth_input`.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ggd_flow.errors import CatalogError
from ggd_flow.features import load_state_dict_strict
from ggd_flow.features.dinov2 import DINOV2_MODELS, IMAGENET_MEAN, IMAGENET_STD, DinoV2Config, DinoVisionTransformer

PATCH = 14
HEAD_FEATURES_2 = 32
"""Channels between the two last convolutions of the official head (fixed for every size)."""


@dataclass(frozen=True)
class DepthAnythingConfig:
    """Architecture of one Depth Anything V2 size (the official ``model_configs`` plus its encoder)."""

    encoder: DinoV2Config
    """The DINOv2 encoder (the published sizes, without registers)."""
    features: int
    """Channels of the fusion path (``features`` in the official code)."""
    out_channels: tuple[int, int, int, int]
    """Channels of the four reassembled token maps, finest first."""
    layers: tuple[int, int, int, int]
    """Encoder blocks (0-based) whose normed tokens feed the head (the official ``intermediate_layer_idx``)."""


DEPTH_ANYTHING_MODELS: dict[str, DepthAnythingConfig] = {
    "vits": DepthAnythingConfig(DINOV2_MODELS["dinov2_vits14"][0], 64, (48, 96, 192, 384), (2, 5, 8, 11)),
    "vitb": DepthAnythingConfig(DINOV2_MODELS["dinov2_vitb14"][0], 128, (96, 192, 384, 768), (2, 5, 8, 11)),
    "vitl": DepthAnythingConfig(DINOV2_MODELS["dinov2_vitl14"][0], 256, (256, 512, 1024, 1024), (4, 11, 17, 23)),
}
"""``encoder -> architecture``, from the official repository's model configs (github.com/DepthAnything/Depth-Anything-V2)."""


class ResidualConvUnit(nn.Module):
    """``x + conv2(relu(conv1(relu(x))))`` (no batch norm in the published models)."""

    def __init__(self, features: int):
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, 3, padding=1)
        self.conv2 = nn.Conv2d(features, features, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, C, h, w] -> [B, C, h, w]
        # The first ReLU must not be in place: x is also the skip connection.
        return x + self.conv2(F.relu(self.conv1(F.relu(x)), inplace=True))


class FusionBlock(nn.Module):
    """RefineNet-style fusion: add the refined skip map, refine, upsample (bilinear, corners aligned), 1x1 conv.

    Registration order (``out_conv`` first) is the official one, which gives the checkpoint's key order.
    """

    def __init__(self, features: int):
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, 1)
        self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(
        self,
        path: torch.Tensor,  # [B, C, h, w]
        skip: torch.Tensor | None,  # [B, C, h, w], or None for the coarsest level
        size: tuple[int, int] | None,  # output (h', w'); None doubles h and w
    ) -> torch.Tensor:  # [B, C, h', w']
        if skip is not None:
            path = path + self.resConfUnit1(skip)
        path = self.resConfUnit2(path)
        resize = {"size": size} if size is not None else {"scale_factor": 2}
        return self.out_conv(F.interpolate(path, mode="bilinear", align_corners=True, **resize))


class Scratch(nn.Module):
    """The fusion part of the head, named as in the official code (``depth_head.scratch.*``)."""

    def __init__(self, out_channels: tuple[int, ...], features: int, metric: bool):
        super().__init__()
        for number, channels in enumerate(out_channels, start=1):
            self.add_module(f"layer{number}_rn", nn.Conv2d(channels, features, 3, padding=1, bias=False))
        for number in range(1, 5):
            self.add_module(f"refinenet{number}", FusionBlock(features))
        self.output_conv1 = nn.Conv2d(features, features // 2, 3, padding=1)
        self.output_conv2 = nn.Sequential(
            nn.Conv2d(features // 2, HEAD_FEATURES_2, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(HEAD_FEATURES_2, 1, 1),
            nn.Sigmoid() if metric else nn.ReLU(inplace=True),
        )


class DPTHead(nn.Module):
    """Dense prediction head (Ranftl et al., 2021) over four token maps of the encoder, without the class token
    (the published Depth Anything V2 models do not read it out)."""

    def __init__(self, embed_dim: int, features: int, out_channels: tuple[int, int, int, int], metric: bool):
        super().__init__()
        self.projects = nn.ModuleList(nn.Conv2d(embed_dim, channels, 1) for channels in out_channels)
        self.resize_layers = nn.ModuleList([
            nn.ConvTranspose2d(out_channels[0], out_channels[0], kernel_size=4, stride=4),
            nn.ConvTranspose2d(out_channels[1], out_channels[1], kernel_size=2, stride=2),
            nn.Identity(),
            nn.Conv2d(out_channels[3], out_channels[3], kernel_size=3, stride=2, padding=1),
        ])
        self.scratch = Scratch(out_channels, features, metric)

    def forward(
        self,
        patch_tokens: list[torch.Tensor],  # 4 x [B, h * w, D], finest level's block first
        grid_hw: tuple[int, int],  # (h, w) patch grid
    ) -> torch.Tensor:  # [B, 1, 14 h, 14 w], after the last activation
        assert len(patch_tokens) == 4, f"the head takes four token maps, got {len(patch_tokens)}"
        grid_h, grid_w = grid_hw
        scratch = self.scratch
        levels = []
        for number, (tokens, project, resize) in enumerate(zip(patch_tokens, self.projects, self.resize_layers), start=1):
            batch, count, dim = tokens.shape
            assert count == grid_h * grid_w, f"token map {number} has {count} tokens for a {grid_h}x{grid_w} grid"
            grid = tokens.transpose(1, 2).reshape(batch, dim, grid_h, grid_w)
            levels.append(getattr(scratch, f"layer{number}_rn")(resize(project(grid))))
        # Coarsest to finest: each fusion upsamples to the next finer level's size; the finest one doubles it.
        path = scratch.refinenet4(levels[3], None, tuple(levels[2].shape[-2:]))
        path = scratch.refinenet3(path, levels[2], tuple(levels[1].shape[-2:]))
        path = scratch.refinenet2(path, levels[1], tuple(levels[0].shape[-2:]))
        path = scratch.refinenet1(path, levels[0], None)
        path = F.interpolate(scratch.output_conv1(path), size=(grid_h * PATCH, grid_w * PATCH), mode="bilinear",
                             align_corners=True)
        return scratch.output_conv2(path)


class DepthAnythingV2(nn.Module):
    """Depth Anything V2: ``forward(images [B, 3, H, W]) -> [B, H, W]`` (see the module docstring).

    Parameters start empty (zeros); :func:`build_depth_anything_v2` always loads a checkpoint.
    """

    def __init__(self, config: DepthAnythingConfig, max_depth: float | None = None):
        super().__init__()
        self.config = config
        self.max_depth = max_depth
        self.pretrained = DinoVisionTransformer(config.encoder)
        self.depth_head = DPTHead(config.encoder.embed_dim, config.features, config.out_channels, metric=max_depth is not None)

    @property
    def is_metric(self) -> bool:
        return self.max_depth is not None

    def intermediate_tokens(self, images: torch.Tensor) -> list[torch.Tensor]:  # [B, 3, H, W] -> 4 x [B, 1 + h * w, D]
        """``images [B, 3, H, W]`` -> the normed tokens ``[B, 1 + h * w, D]`` (class token first) of the four blocks
        the head reads."""
        return self.pretrained.intermediate_tokens(images, self.config.layers)

    def forward(self, images: torch.Tensor) -> torch.Tensor:  # [B, 3, H, W] -> [B, H, W]
        """``images [B, 3, H, W]`` ImageNet-normalised RGB, H and W multiples of 14 -> ``[B, H, W]``: relative
        inverse depth (>= 0, up to scale and shift) or, for a metric model, metres in ``(0, max_depth)``."""
        height, width = images.shape[-2:]
        tokens = self.intermediate_tokens(images)  # asserts the input's shape
        depth = self.depth_head([layer[:, 1:] for layer in tokens], (height // PATCH, width // PATCH))[:, 0]
        return depth * self.max_depth if self.is_metric else depth

    def fused_for_inference(self) -> "DepthAnythingV2":
        """A copy whose encoder has its LayerScales folded (:meth:`DinoVisionTransformer.fused_for_inference`): the
        same function up to rounding, for running (``ggd_flow.features.extract.for_inference`` calls it)."""
        # The memo hands deepcopy the folded encoder (itself a copy) in place of the original: no second copy of it.
        return copy.deepcopy(self, {id(self.pretrained): self.pretrained.fused_for_inference()}).eval()


def build_depth_anything_v2(encoder: str, state_dict: dict, max_depth: float | None = None,
                            source: str = "the given state_dict") -> DepthAnythingV2:
    """Depth Anything V2 of size ``encoder`` (vits | vitb | vitl) with the official checkpoint ``state_dict`` loaded
    strictly, in eval mode: relative when ``max_depth`` is None, else metric with that full scale in metres.
    ``source`` names the checkpoint in the error that lists every missing, unexpected and mis-shaped key."""
    if encoder not in DEPTH_ANYTHING_MODELS:
        raise CatalogError(f"unknown Depth Anything V2 encoder {encoder!r}; use one of {list(DEPTH_ANYTHING_MODELS)}")
    if max_depth is not None and not max_depth > 0:
        raise CatalogError(f"max_depth is {max_depth!r}; a metric model needs a full scale > 0 metres")
    model = DepthAnythingV2(DEPTH_ANYTHING_MODELS[encoder], max_depth)
    load_state_dict_strict(model, state_dict, source, setting="depth.encoder and depth.head")
    return model.eval()


def depth_input_size(frame_hw: tuple[int, int], input_size: int | None) -> tuple[int, int]:
    """The network's input (H, W) for frames of ``frame_hw``, as the official ``image2tensor`` resizes: both sides
    scaled by the factor that brings the shorter one to ``input_size``, each rounded to the nearest multiple of 14
    but never below ``input_size`` (cv2 ``Resize(keep_aspect_ratio, lower_bound, ensure_multiple_of=14)``).
    ``input_size`` None: the shorter side rounded down to a multiple of 14, so frames are never enlarged."""
    height, width = (int(side) for side in frame_hw)
    assert min(height, width) >= PATCH, f"frames of {frame_hw} are smaller than one {PATCH}-pixel patch"
    target = input_size if input_size is not None else min(height, width) // PATCH * PATCH
    scale = max(target / height, target / width)

    def constrain(side: float) -> int:
        rounded = int(np.round(side / PATCH) * PATCH)
        return rounded if rounded >= target else int(np.ceil(side / PATCH) * PATCH)

    return constrain(scale * height), constrain(scale * width)


def frames_to_depth_input(frames: np.ndarray, input_size: int | None) -> torch.Tensor:  # [B, H, W, 3] -> [B, 3, H_in, W_in]
    """``frames [B, H, W, 3]`` uint8 RGB -> ``[B, 3, H_in, W_in]`` float32, ImageNet-normalised, at
    :func:`depth_input_size`, as the official ``image2tensor``: RGB / 255 in float64, resized with OpenCV's bicubic
    (``INTER_CUBIC``), ``(x - mean) / std``, then float32. (OpenCV's float32 bicubic differs by up to 2e-5 here; the
    float64 pass costs about a millisecond per frame.)"""
    assert frames.ndim == 4 and frames.shape[-1] == 3 and frames.dtype == np.uint8, (
        f"frames must be [B, H, W, 3] uint8, got {frames.shape} {frames.dtype}"
    )
    in_h, in_w = depth_input_size(frames.shape[1:3], input_size)
    mean, std = np.asarray(IMAGENET_MEAN), np.asarray(IMAGENET_STD)
    images = [(cv2.resize(frame / 255.0, (in_w, in_h), interpolation=cv2.INTER_CUBIC) - mean) / std for frame in frames]
    return torch.from_numpy(np.stack(images).astype(np.float32)).permute(0, 3, 1, 2).contiguous()


def predict_depth(
    model: DepthAnythingV2,  # in eval mode, possibly bfloat16 (``for_inference``)
    frames: np.ndarray,  # [B, H, W, 3] uint8 RGB
    input_size: int | None,
) -> np.ndarray:  # [B, H, W] float32 at the frames' size
    """Depth of ``frames``: preprocessed (:func:`frames_to_depth_input`), run at the model's dtype and device, and
    resized back to the frames' size bilinearly with aligned corners (the official ``infer_image``), in float32."""
    parameter = next(model.parameters())
    images = frames_to_depth_input(frames, input_size).to(parameter.device)
    with torch.inference_mode():
        depth = model(images.to(parameter.dtype)).float()  # cast after the float32 normalisation
        depth = F.interpolate(depth[:, None], size=tuple(frames.shape[1:3]), mode="bilinear", align_corners=True)[:, 0]
    assert depth.shape == frames.shape[:3], f"depth {tuple(depth.shape)} for frames {frames.shape}"
    return depth.cpu().numpy()


def fixture_rule_state_dict(model: DepthAnythingV2, seed_base: int) -> dict[str, torch.Tensor]:
    """Random weights in ``model``'s key layout by the rule of the parity fixture
    (``../shared/fixtures/depth_anything_v2/dav2_vits_parity.pt``, ``rule``): key i in the official order gets a
    generator seeded ``seed_base + i``; layer scales 0.1 + 0.05 N, norm weights 1 + 0.1 N, biases 0.02 N, position
    embedding and tokens 0.02 N, other weights N / sqrt(fan_in) (transposed convolutions: fan_in over their
    output channels, the second axis). For the parity test, the stage's end-to-end tests and the benchmark: no
    official weights can be downloaded here."""
    state = {}
    for index, (key, value) in enumerate(model.state_dict().items()):
        generator = torch.Generator().manual_seed(seed_base + index)
        shape = tuple(value.shape)

        def normal() -> torch.Tensor:
            return torch.randn(shape, generator=generator)

        if key.endswith(("ls1.gamma", "ls2.gamma")):
            state[key] = 0.1 + 0.05 * normal()
        elif key.endswith("weight") and len(shape) == 1:
            state[key] = 1 + 0.1 * normal()
        elif key.endswith("bias"):
            state[key] = 0.02 * normal()
        elif key.rpartition(".")[2] in ("pos_embed", "cls_token", "mask_token"):
            state[key] = 0.02 * normal()
        else:
            transposed = key.startswith("depth_head.resize_layers.") and isinstance(
                model.depth_head.resize_layers[int(key.split(".")[2])], nn.ConvTranspose2d)
            fan_in = value.numel() / shape[1 if transposed else 0]
            state[key] = normal() * (1 / fan_in) ** 0.5
    return state

