"""ALIKE dense descriptor network (Zhao et al., IEEE T-MM 2022), inference only.

Four convolutional stages at strides 1, 2, 8 and 32; each is reduced by a bias-free 1x1 conv to
``dim / 4`` channels, upsampled bilinearly (``align_corners=True``) to full resolution and
concatenated; ``alike-l`` adds a 1x1 conv + ReLU (``convhead1``); a bias-free 1x1 conv
(``convhead2``) gives ``dim`` descriptor channels (L2-normalised) and one score logit (sigmoid).
Inputs are zero-padded at the bottom/right to multiples of 32 and the outputs cropped back.

:meth:`ALike.forward` is the plain full-resolution reference. :meth:`ALike.patch_descriptors` is
the fast path used for features: averaging over a patch, the bilinear upsampling and the 1x1
``convhead2`` are all linear, so they commute. Each scale is averaged onto the patch grid straight
from its low-resolution map (one small matrix per axis, upsampling and averaging combined) and the
head runs on the patch grid only; the full-resolution maps are never built (except for ``alike-l``,
whose ``convhead1`` ReLU sits between the upsampling and the average). :meth:`ALike.fused_for_inference`
folds the BatchNorms into the convolutions for that path. The L2 normalisation does
not commute with averaging: the patch descriptor is the L2-normalised mean of the *unnormalised*
descriptors of its pixels (see :func:`patch_descriptors_reference`).
"""

from __future__ import annotations

import copy
import functools

import torch
import torch.nn.functional as F
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from ggd_flow.features import load_state_dict_strict

ALIKE_CHANNELS: dict[str, tuple[int, int, int, int, int]] = {
    "alike-t": (8, 16, 32, 64, 64),
    "alike-n": (16, 32, 64, 128, 128),
    "alike-l": (32, 64, 128, 128, 128),
}
"""``name -> (c1, c2, c3, c4, dim)`` of the published networks."""

ALIKE_WITH_HEAD1 = frozenset({"alike-l"})
"""Networks with the extra ``convhead1`` (1x1 conv + ReLU at full resolution)."""

PAD_MULTIPLE = 32
"""Input sides are padded to a multiple of the coarsest stride."""

SCALE_STRIDES = (1, 2, 8, 32)
"""Stride of each of the four stages' outputs relative to the (padded) input."""


def conv3x3(in_channels: int, out_channels: int) -> nn.Conv2d:
    return nn.Conv2d(in_channels, out_channels, kernel_size=3, padding=1, bias=False)


class ConvBlock(nn.Module):
    """Two 3x3 conv + BatchNorm + ReLU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv1 = conv3x3(in_channels, out_channels)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = conv3x3(out_channels, out_channels)
        self.bn2 = nn.BatchNorm2d(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, Cin, H, W] -> [B, Cout, H, W]
        # In-place ReLUs: no fresh full-resolution buffer per activation (these layers are memory-bound).
        x = F.relu(self.bn1(self.conv1(x)), inplace=True)
        return F.relu(self.bn2(self.conv2(x)), inplace=True)


class ResBlock(ConvBlock):
    """A ResNet basic block whose shortcut is a 1x1 conv with bias (channel counts differ)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__(in_channels, out_channels)
        self.downsample = nn.Conv2d(in_channels, out_channels, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, Cin, H, W] -> [B, Cout, H, W]
        residual = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)), inplace=True)))
        return F.relu(residual + self.downsample(x), inplace=True)


class ALike(nn.Module):
    """One ALIKE network; submodule names are the checkpoint's keys."""

    def __init__(self, name: str):
        super().__init__()
        if name not in ALIKE_CHANNELS:
            raise ValueError(f"unknown ALIKE network '{name}'; known: {sorted(ALIKE_CHANNELS)}")
        c1, c2, c3, c4, dim = ALIKE_CHANNELS[name]
        self.name = name
        self.dim = dim
        self.block1 = ConvBlock(3, c1)
        self.block2 = ResBlock(c1, c2)
        self.block3 = ResBlock(c2, c3)
        self.block4 = ResBlock(c3, c4)
        self.conv1, self.conv2, self.conv3, self.conv4 = (
            nn.Conv2d(channels, dim // 4, kernel_size=1, bias=False) for channels in (c1, c2, c3, c4)
        )
        self.convhead1 = nn.Conv2d(dim, dim, kernel_size=1, bias=False) if name in ALIKE_WITH_HEAD1 else None
        self.convhead2 = nn.Conv2d(dim, dim + 1, kernel_size=1, bias=False)

    def scale_maps(self, padded: torch.Tensor) -> list[torch.Tensor]:
        """The four reduced stage outputs ``[B, dim/4, H/s, W/s]`` for s in ``SCALE_STRIDES``
        of a padded input ``[B, 3, H, W]`` (H, W multiples of 32)."""
        x1 = self.block1(padded)
        x2 = self.block2(F.max_pool2d(x1, 2))
        x3 = self.block3(F.max_pool2d(x2, 4))
        x4 = self.block4(F.max_pool2d(x3, 4))
        reducers = (self.conv1, self.conv2, self.conv3, self.conv4)
        return [F.relu(conv(x), inplace=True) for conv, x in zip(reducers, (x1, x2, x3, x4))]

    def full_resolution_features(self, padded: torch.Tensor) -> torch.Tensor:
        """The four scales upsampled and concatenated, through ``convhead1`` when the network has
        it: ``[B, dim, H, W]`` for a padded input ``[B, 3, H, W]``."""
        maps = self.scale_maps(padded)
        upsampled = [maps[0]] + [
            F.interpolate(x, scale_factor=stride, mode="bilinear", align_corners=True)
            for x, stride in zip(maps[1:], SCALE_STRIDES[1:])
        ]
        features = torch.cat(upsampled, dim=1)
        return F.relu(self.convhead1(features)) if self.convhead1 is not None else features

    def raw_dense_map(self, images: torch.Tensor) -> torch.Tensor:
        """Unnormalised head output ``[B, dim + 1, H, W]`` at full resolution (descriptor channels,
        then the score logit) for ``images [B, 3, H, W]``: the plain reference computation."""
        height, width = images.shape[-2:]
        return self.convhead2(self.full_resolution_features(pad_to_multiple(images, PAD_MULTIPLE)))[..., :height, :width]

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``images [B, 3, H, W]`` RGB in [0, 1], any H, W -> ``(descriptor_map [B, dim, H, W]``
        L2-normalised over channels, ``scores_map [B, 1, H, W]`` in (0, 1))."""
        assert images.ndim == 4 and images.shape[1] == 3, f"images must be [B, 3, H, W], got {tuple(images.shape)}"
        raw = self.raw_dense_map(images)
        return F.normalize(raw[:, :-1], p=2, dim=1), torch.sigmoid(raw[:, -1:])

    def fused_for_inference(self) -> "ALike":
        """A copy with every BatchNorm folded into the convolution before it (exact in eval mode:
        BN is then a per-channel affine map); saves one memory pass per layer. Its state dict has
        no ``bn*`` keys, so it is for running, not for saving."""
        fused = copy.deepcopy(self).eval()
        for block in (fused.block1, fused.block2, fused.block3, fused.block4):
            block.conv1, block.bn1 = fuse_conv_bn_eval(block.conv1, block.bn1), nn.Identity()
            block.conv2, block.bn2 = fuse_conv_bn_eval(block.conv2, block.bn2), nn.Identity()
        return fused

    def patch_descriptors(self, images: torch.Tensor, patch_size: int) -> torch.Tensor:
        """Fast path: ``images [B, 3, H, W]`` (H, W multiples of ``patch_size``) -> one
        L2-normalised descriptor per patch ``[B, dim, H/p, W/p]`` without full-resolution maps
        (equal to :func:`patch_descriptors_reference`)."""
        _, channels, height, width = images.shape
        assert channels == 3 and height % patch_size == 0 and width % patch_size == 0, (
            f"images must be [B, 3, H, W] with H, W multiples of {patch_size}, got {tuple(images.shape)}"
        )
        # Channels-last: oneDNN runs these narrow convolutions 2-3x faster than on NCHW.
        padded = pad_to_multiple(images, PAD_MULTIPLE).contiguous(memory_format=torch.channels_last)
        if self.convhead1 is not None:
            # convhead1's ReLU acts per full-resolution pixel: only convhead2 may move past the average.
            features = self.full_resolution_features(padded)[..., :height, :width]
            pooled = F.avg_pool2d(features, patch_size).permute(0, 2, 3, 1)
        else:
            maps = self.scale_maps(padded)
            pooled = torch.cat(
                [_upsample_and_pool(x, stride, (height, width), patch_size) for x, stride in zip(maps, SCALE_STRIDES)],
                dim=-1,
            )  # [B, H/p, W/p, dim]
        descriptors = torch.matmul(pooled, self.convhead2.weight[: self.dim, :, 0, 0].T)  # the head's descriptor rows
        return F.normalize(descriptors.float(), p=2, dim=-1).permute(0, 3, 1, 2)


def patch_descriptors_reference(model: ALike, images: torch.Tensor, patch_size: int) -> torch.Tensor:
    """Plain definition of :meth:`ALike.patch_descriptors`: the full-resolution unnormalised
    descriptors averaged over each ``p x p`` patch, then L2-normalised. ``[B, 3, H, W] -> [B, dim, H/p, W/p]``."""
    raw = model.raw_dense_map(images)[:, : model.dim]
    return F.normalize(F.avg_pool2d(raw, patch_size), p=2, dim=1)


def pad_to_multiple(images: torch.Tensor, multiple: int) -> torch.Tensor:
    """Zero-pad ``[B, C, H, W]`` at the bottom and right to sides that are multiples of ``multiple``."""
    height, width = images.shape[-2:]
    return F.pad(images, (0, -width % multiple, 0, -height % multiple))


def _upsample_and_pool(scale_map: torch.Tensor, stride: int, size_hw: tuple[int, int], patch_size: int) -> torch.Tensor:
    """``avg_pool(crop(upsample(scale_map)))`` for a map at ``stride``, as one small matrix product
    per axis: ``[B, C, h, w]`` (channels-last) -> ``[B, H/p, W/p, C]``."""
    batch, channels, low_h, low_w = scale_map.shape
    # Under torch.compile the matrices become graph constants, so the cache is bypassed (as dynamo
    # would do anyway, with a warning).
    matrix = _upsample_pool_matrix.__wrapped__ if torch.compiler.is_compiling() else _upsample_pool_matrix
    rows = matrix(low_h, stride, size_hw[0], patch_size).to(scale_map.dtype)  # [H/p, h]
    cols = matrix(low_w, stride, size_hw[1], patch_size).to(scale_map.dtype)  # [W/p, w]
    pixels = scale_map.permute(0, 2, 3, 1)  # [B, h, w, C], a view when the map is channels-last
    along_rows = torch.matmul(rows, pixels.reshape(batch, low_h, low_w * channels))  # [B, H/p, w * C]
    pooled = torch.matmul(cols, along_rows.reshape(batch * rows.shape[0], low_w, channels))  # [B * H/p, W/p, C]
    return pooled.reshape(batch, rows.shape[0], cols.shape[0], channels)


@functools.lru_cache(maxsize=64)
def _upsample_pool_matrix(low: int, stride: int, kept: int, patch_size: int) -> torch.Tensor:
    """``[kept / p, low]`` float32 matrix that upsamples one axis of ``low`` samples by ``stride``
    (bilinear, align_corners=True, exactly as the reference: it is that interpolation applied to
    the identity), keeps the first ``kept`` samples and averages each run of ``p``."""
    identity = torch.eye(low)[None, None]  # [1, 1, low, low]
    upsample = F.interpolate(identity, size=(low * stride, low), mode="bilinear", align_corners=True)[0, 0]
    return upsample[:kept].reshape(kept // patch_size, patch_size, low).mean(dim=1)


def build_alike(name: str, state_dict: dict, source: str = "the given state_dict") -> ALike:
    """The ALIKE network ``name`` (``alike-t``, ``alike-n`` or ``alike-l``) with weights
    ``state_dict`` (loaded strictly), in eval mode."""
    model = ALike(name)
    load_state_dict_strict(model, state_dict, source)
    return model.eval()
