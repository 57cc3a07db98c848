"""Pixel-level mask refiner: sharpens the GMM's upsampled patch logits with the frame and the dense
motion residual (beyond the paper; docs/gmm.md, "Pixel refiner").

The GMM predicts one logit per 14-pixel patch, so its upsampled map cannot follow an object's
outline: even the ground truth pooled to that grid caps J well below 1 (``benchmarks/grid_oracle.py``).
The refiner is a small fully convolutional network at frame resolution over

* the GMM's logits, bilinearly upsampled (``[B, 1, H, W]``),
* the ego-motion residual of the flow stage in cue units (``[B, 2, H, W]``), log-compressed, plus its
  magnitude divided by the frame's mean magnitude (the refiner's own constants of the cue encoding,
  see :mod:`ggd_flow.motion.cue_encoding` for why they differ from the GMM's),
* the RGB frame in [0, 1] (``[B, 3, H, W]``), centred,
* its own probability of frame t-1 warped into frame t with the flow (``[B, 1, H, W]``, zeros at
  frame 0): a pixel-level memory of the outline, which the patch-level GMM cannot keep,

and outputs ``logits + delta``. The last layer starts at zero, so an untrained refiner is the
identity. Dilated 3x3 convolutions give it a receptive field of about 30 pixels: enough to snap a
boundary to an image edge or a residual edge, too little to learn what the objects look like.
Causal like the GMM: frame t's output uses frame t's inputs, the GMM's output for frame t and the
refiner's own output for frame t-1 only. Because that memory input is the refiner's own output,
training unrolls it over a few consecutive frames (``RefinerTrainConfig.unroll``), as the GMM's
mask feedback: trained on a fixed stand-in for its previous output instead, the refiner learnt to
copy it and drifted at inference (validation J fell from 0.57 to 0.43 within 2000 steps).

This module is the refiner itself (what inference needs); its training is
:mod:`ggd_flow.motion.refine_train`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ggd_flow.config import config_from_dict
from ggd_flow.motion.cue_encoding import REFINER_FRAME_FLOOR, relative_to_frame, signed_log
from ggd_flow.motion.flow import cue_scale

RESIDUAL_CHANNELS = 2
RGB_CHANNELS = 3


@dataclass(frozen=True)
class RefinerConfig:
    """Architecture of the pixel refiner (catalog block ``gmm.refiner:``)."""

    width: int = 8
    """Channels of the hidden layers."""
    dilations: tuple[int, ...] = (1, 2, 4, 8)
    """One residual 3x3 convolution per entry, with that dilation (receptive field 1 + 2 (1 + sum))."""
    use_rgb: bool = True
    """Give the refiner the RGB frame (image edges); False: logits and residual only."""
    use_residual: bool = True
    """Give the refiner the dense ego-motion residual; False: logits (and RGB) only."""
    use_previous: bool = False
    """Give the refiner its own probability of frame t-1, warped into frame t with the flow stage's
    flow (pixel-level memory of the outline; zeros at frame 0; trained unrolled, see
    ``RefinerTrainConfig.unroll``). Off by default: measured no better, with a wider spread between
    training runs (docs/gmm.md, "Pixel refiner")."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))
        if self.width < 1 or not self.dilations or min(self.dilations) < 1:
            raise ValueError(f"refiner width must be >= 1 and dilations non-empty and >= 1, got {self}")

    @property
    def in_channels(self) -> int:
        return 1 + (RESIDUAL_CHANNELS + 1) * self.use_residual + RGB_CHANNELS * self.use_rgb + self.use_previous

    def to_dict(self) -> dict:
        return {**asdict(self), "dilations": list(self.dilations)}

    @classmethod
    def from_dict(cls, values: dict) -> "RefinerConfig":
        return config_from_dict(cls, values, "the refiner config", error=ValueError)


def warp_previous(
    previous: torch.Tensor,  # [B, 1, H, W] probability of frame t-1
    flow: torch.Tensor,  # [B, 2, H, W] flow t-1 -> t in pixels (03_flow ``flow`` of frame t)
) -> torch.Tensor:  # [B, 1, H, W] that probability moved into frame t
    """Backward warp: pixel x of frame t takes frame t-1's value at ``x - flow(x)``.

    The stored flow lives on frame t-1's pixels, so using it at frame t's pixel x is exact where the
    flow is locally constant (the background, an object's interior) and off by at most the motion
    itself at a moving outline, which the refiner corrects from the residual and the image. It is
    one bilinear lookup (``grid_sample``, borders replicated), not a forward splat with holes.
    """
    assert previous.ndim == 4 and previous.shape[1] == 1, f"previous must be [B, 1, H, W], got {tuple(previous.shape)}"
    assert flow.shape == (previous.shape[0], 2, *previous.shape[2:]), (
        f"flow must be [B, 2, H, W] = {[previous.shape[0], 2, *previous.shape[2:]]}, got {list(flow.shape)}")
    height, width = previous.shape[2:]
    ys, xs = torch.meshgrid(torch.arange(height, dtype=flow.dtype), torch.arange(width, dtype=flow.dtype), indexing="ij")
    source_x = (xs - flow[:, 0]) * (2.0 / max(width - 1, 1)) - 1.0  # align_corners=True: pixel centres at +-1
    source_y = (ys - flow[:, 1]) * (2.0 / max(height - 1, 1)) - 1.0
    grid = torch.stack([source_x, source_y], dim=-1).to(previous.dtype)  # [B, H, W, 2]
    return F.grid_sample(previous, grid, mode="bilinear", padding_mode="border", align_corners=True)


def encode_residual(residual: torch.Tensor) -> torch.Tensor:
    """``residual: [B, 2, H, W]`` cue units -> ``[B, 3, H, W]``: ``sign(r) log(1 + |r|)`` and the
    magnitude over the frame's mean magnitude (a fast camera's leftover is not a mover); the
    refiner's constants of :mod:`ggd_flow.motion.cue_encoding`."""
    # Not ``norm(dim=1)``: torch's reduction over a 2-long channel axis of NCHW is 30x slower.
    magnitude = residual.square().sum(dim=1, keepdim=True).sqrt_()
    relative = relative_to_frame(magnitude, magnitude, (2, 3), REFINER_FRAME_FLOOR)
    return torch.cat([signed_log(residual), relative], dim=1)


class MaskRefiner(nn.Module):
    """``forward(logits [B,1,H,W], residual [B,2,H,W] | None, rgb [B,3,H,W] | None,
    previous [B,1,H,W] | None) -> logits [B,1,H,W]``."""

    def __init__(self, config: RefinerConfig):
        super().__init__()
        self.config = config
        self.inp = nn.Conv2d(config.in_channels, config.width, 3, padding=1)
        self.blocks = nn.ModuleList(
            nn.Conv2d(config.width, config.width, 3, padding=d, dilation=d) for d in config.dilations
        )
        self.out = nn.Conv2d(config.width, 1, 1)
        nn.init.zeros_(self.out.weight)  # starts as the identity on the GMM's logits
        nn.init.zeros_(self.out.bias)

    def inputs(self, logits: torch.Tensor, residual: torch.Tensor | None, rgb: torch.Tensor | None,
               previous: torch.Tensor | None = None) -> torch.Tensor:
        """The stacked input channels ``[B, in_channels, H, W]``, shapes checked."""
        assert logits.ndim == 4 and logits.shape[1] == 1, f"logits must be [B, 1, H, W], got {tuple(logits.shape)}"
        channels = [logits]
        for name, tensor, used, count in (
            ("residual", residual, self.config.use_residual, RESIDUAL_CHANNELS),
            ("rgb", rgb, self.config.use_rgb, RGB_CHANNELS),
            ("previous", previous, self.config.use_previous, 1),
        ):
            if used != (tensor is not None):
                raise ValueError(f"this refiner {'needs' if used else 'takes no'} {name} input")
            if tensor is None:
                continue
            expected = (logits.shape[0], count, *logits.shape[2:])
            if tuple(tensor.shape) != expected:
                raise ValueError(f"{name} must be {list(expected)} for logits {list(logits.shape)}, got {list(tensor.shape)}")
            channels.append(encode_residual(tensor) if name == "residual" else tensor - 0.5)
        return torch.cat([c.to(logits.dtype) for c in channels], dim=1)

    def forward(
        self,
        logits: torch.Tensor,  # [B, 1, H, W] GMM logits upsampled to the frame size
        residual: torch.Tensor | None = None,  # [B, 2, H, W] ego-motion residual, cue units
        rgb: torch.Tensor | None = None,  # [B, 3, H, W] frame, RGB in [0, 1]
        previous: torch.Tensor | None = None,  # [B, 1, H, W] own probability of frame t-1, warped to t
    ) -> torch.Tensor:  # [B, 1, H, W] refined logits
        # Channels-last: oneDNN runs these narrow convolutions 1.3-2x faster than on NCHW (widths 8 and 16).
        x = self.inputs(logits, residual, rgb, previous).contiguous(memory_format=torch.channels_last)
        hidden = F.relu_(self.inp(x))
        for block in self.blocks:
            hidden = hidden + F.relu_(block(hidden))
        return logits + self.out(hidden)


class PixelInputs(NamedTuple):
    """The refiner's per-frame inputs as tensors; None where the config does not use them."""

    residual: torch.Tensor | None  # [B, 2, H, W] ego-motion residual, cue units
    rgb: torch.Tensor | None  # [B, 3, H, W] RGB in [0, 1]
    flow: torch.Tensor | None  # [B, 2, H, W] flow t-1 -> t in pixels (moves the previous output)


def pixel_inputs(
    config: RefinerConfig,
    frames: np.ndarray | None,  # [B, H, W, 3] uint8 RGB
    residual: np.ndarray | None,  # [B, H, W, 2] ego-motion residual in pixels (03_flow ``residual``)
    flow: np.ndarray | None = None,  # [B, H, W, 2] flow t-1 -> t in pixels (03_flow ``flow``)
) -> PixelInputs:
    """The refiner's frame inputs as tensors, only those ``config`` uses (one conversion for
    training and inference)."""
    needed = (("the flow stage's dense residual", residual, config.use_residual),
              ("the RGB frames", frames, config.use_rgb),
              ("the flow stage's dense flow", flow, config.use_previous))
    for what, array, used in needed:
        if used and array is None:
            raise ValueError(f"this refiner needs {what}")
    residual_t = rgb_t = flow_t = None
    if config.use_residual:
        residual_t = torch.from_numpy(np.asarray(residual, np.float32) / cue_scale(residual.shape[1:3])).permute(0, 3, 1, 2)
    if config.use_rgb:
        rgb_t = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    if config.use_previous:
        flow_t = torch.from_numpy(np.asarray(flow, np.float32)).permute(0, 3, 1, 2)
    return PixelInputs(residual_t, rgb_t, flow_t)


def memory_input(previous: torch.Tensor, flow: torch.Tensor | None, first: torch.Tensor) -> torch.Tensor:
    """The memory channel of a frame: ``previous [B, 1, H, W]`` (probability of the frame before)
    warped by the frame's ``flow [B, 2, H, W]``, zero where ``first [B]`` (frame 0 has no past)."""
    return warp_previous(previous, flow) * (~first).to(previous.dtype).view(-1, 1, 1, 1)
