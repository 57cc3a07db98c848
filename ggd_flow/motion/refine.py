"""Pixel-level mask refiner: sharpens the GMM's upsampled patch logits with the frame and the dense
motion residual (beyond the paper; docs/gmm.md, "Pixel refiner").

The GMM predicts one logit per 14-pixel patch, so its upsampled map cannot follow an object's
outline: even the ground truth pooled to that grid caps J well below 1 (``benchmarks/grid_oracle.py``).
The refiner is a small fully convolutional network at frame resolution over

* the GMM's logits, bilinearly upsampled (``[B, 1, H, W]``),
* the ego-motion residual of the flow stage in cue units (``[B, 2, H, W]``), log-compressed, plus its
  magnitude divided by the frame's mean magnitude (as the GMM's cue encoding),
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
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from typing import Callable, NamedTuple, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from ggd_flow.config import config_from_dict, require_numbers
from ggd_flow.errors import CatalogError
from ggd_flow.motion.flow import cue_scale
from ggd_flow.motion.gmm import GMM, stream_logits
from ggd_flow.motion.train import TrainConfig, TrainingSequence, combined_loss, cosine_decay, draw_sequence, upsample_logits

RESIDUAL_CHANNELS = 2
RGB_CHANNELS = 3


@dataclass(frozen=True)
class RefinerConfig:
    """Architecture of the pixel refiner (catalog block ``gmm.refiner:``)."""

    width: int = 16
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
    magnitude over the frame's mean magnitude (a fast camera's leftover is not a mover)."""
    magnitude = residual.norm(dim=1, keepdim=True)
    relative = magnitude / (magnitude.mean(dim=(2, 3), keepdim=True) + 0.05)
    return torch.cat([torch.sign(residual) * torch.log1p(residual.abs()), relative], dim=1)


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
        x = self.inputs(logits, residual, rgb, previous)
        hidden = F.relu(self.inp(x))
        for block in self.blocks:
            hidden = hidden + F.relu(block(hidden))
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


@dataclass(frozen=True)
class RefinerTrainConfig:
    """Optimisation of the refiner (catalog block ``gmm.refiner_training:``); the GMM is frozen and
    the loss is the GMM's (``gmm.lambda_*``), on full-resolution crops."""

    steps: int = 4000
    """Maximum optimiser steps."""
    batch_size: int = 8
    """Crops per step."""
    crop: int = 128
    """Side of the square training crops in pixels (smaller frames are used whole)."""
    lr: float = 1e-3
    """AdamW learning rate (cosine decay to 5 % over ``steps``, as the GMM's)."""
    weight_decay: float = 0.01
    """AdamW weight decay."""
    eval_every: int = 500
    """Steps between validation passes."""
    patience: int = 3
    """Stop after this many validation passes without a better validation J."""
    flip_prob: float = 0.5
    """Probability of a horizontal flip of a crop (the residual's x component negated)."""
    logit_noise: float = 0.0
    """Standard deviation of Gaussian noise added to the GMM's patch logits of a crop: on its own
    training sequences the GMM is more confident and more often right than on unseen ones."""
    logit_scale: float = 0.0
    """The patch logits of a crop are multiplied by ``exp(u)``, ``u`` uniform in +-logit_scale."""
    toy_fraction: float = 0.4
    """Fraction of crops from synthetic toy sequences (when there are any)."""
    unroll: int = 4
    """Consecutive frames per crop for a refiner with the memory input (``use_previous``): it runs
    the first ``unroll - 1`` without gradient, each on its own warped output of the frame before
    (the first on the frozen GMM's probability), and the loss is on the last."""
    seed: int = 0
    """Seed of initialisation and of every crop drawn."""

    def __post_init__(self) -> None:
        require_numbers(self, "gmm.refiner_training")
        if min(self.steps, self.batch_size, self.crop, self.eval_every, self.unroll) < 1:
            raise CatalogError("gmm.refiner_training: steps, batch_size, crop, eval_every and unroll must be >= 1")

    @classmethod
    def from_dict(cls, values: dict) -> "RefinerTrainConfig":
        return config_from_dict(cls, values, "params.gmm.refiner_training")


def sequence_logits(gmm: GMM, sequence: TrainingSequence) -> np.ndarray:  # [N, H', W'] float32
    """The frozen GMM's causal patch logits for every frame of ``sequence`` (as inference makes them)."""
    cues = sequence.per_frame("cue") if gmm.config.cue_channels else None
    with torch.no_grad():
        return np.stack([logits.numpy() for logits in stream_logits(gmm, sequence.per_frame("features"), cues)])


def sample_crops(
    sequences: Sequence[TrainingSequence],
    logits: dict[str, np.ndarray],  # sequence name -> [N, H', W'] GMM logits
    refiner_config: RefinerConfig,
    config: RefinerTrainConfig,
    step: int,
) -> dict[str, torch.Tensor | None]:
    """Step ``step``'s batch: ``batch_size`` crops at random frames t of one sequence (a batch
    shares a frame size), each with its K frames ``t-K+1 .. t`` clamped at frame 0 (K =
    ``config.unroll`` with the memory input, else 1):

    ``logits [B, K, 1, c, c]`` (upsampled GMM logits), ``residual [B, K, 2, c, c]``, ``rgb [B, K, 3, c, c]``,
    ``flow [B, K, 2, c, c]`` (None where the refiner does not use them), ``first [B, K] bool`` (frame 0:
    no previous output), ``initial [B, 1, c, c]`` (the GMM's probability of the frame before the first
    one, where the memory starts) and ``target [B, c, c]`` (frame t's ground truth).
    """
    rng = np.random.default_rng([config.seed, step])
    logit_rng = np.random.default_rng([config.seed, step, 1])  # separate: the noise settings do not move the crops
    sequence = draw_sequence(sequences, config.toy_fraction, rng)
    height, width = sequence.masks.shape[1:]
    crop_h, crop_w = min(config.crop, height), min(config.crop, width)
    count = config.unroll if refiner_config.use_previous else 1
    used = {"frames": refiner_config.use_rgb, "residual": refiner_config.use_residual, "flow": refiner_config.use_previous}
    sources = {name: getattr(sequence, name) if needed else None for name, needed in used.items()}  # read only what is used
    parts: dict[str, list] = {"logits": [], "initial": [], "first": [], "target": [], **{name: [] for name in sources}}

    def upsampled(t: int, scale: float) -> np.ndarray:  # [H, W] one frame's GMM logits at the frame size
        patch = logits[sequence.name][t] * scale
        patch = patch + logit_rng.normal(0.0, config.logit_noise, patch.shape)
        return upsample_logits(torch.from_numpy(patch.astype(np.float32)[None]), (height, width))[0].numpy()

    for _ in range(config.batch_size):
        t = int(rng.integers(0, len(sequence)))
        top, left = int(rng.integers(0, height - crop_h + 1)), int(rng.integers(0, width - crop_w + 1))
        flip = rng.random() < config.flip_prob
        scale = float(np.exp(logit_rng.uniform(-config.logit_scale, config.logit_scale)))

        def crop(array: np.ndarray, negate_x: bool = False) -> np.ndarray:  # RGB stays uint8, the rest float32
            array = np.asarray(array)[top : top + crop_h, left : left + crop_w]
            if array.dtype != np.uint8:
                array = array.astype(np.float32)
            if flip:
                array = array[:, ::-1].copy()
                if negate_x:
                    array[..., 0] = -array[..., 0]
            return array

        times = [t - count + 1 + k for k in range(count)]
        parts["logits"].append(np.stack([crop(upsampled(max(u, 0), scale)) for u in times]))
        parts["first"].append([u <= 0 for u in times])
        before = times[0] - 1  # the memory starts from the GMM's probability of this frame
        parts["initial"].append(crop(1 / (1 + np.exp(-upsampled(before, scale))))
                                if refiner_config.use_previous and before >= 0 else np.zeros((crop_h, crop_w), np.float32))
        parts["target"].append(crop(sequence.masks[t]))
        for name, array in sources.items():
            parts[name].append(None if array is None else np.stack([crop(array[max(u, 0)], name != "frames") for u in times]))

    def stacked(name: str) -> np.ndarray | None:  # [B * K, ...] frames of every crop in order
        return None if parts[name][0] is None else np.concatenate(parts[name])

    inputs = pixel_inputs(refiner_config, stacked("frames"), stacked("residual"), stacked("flow"))

    def per_crop(tensor: torch.Tensor | None) -> torch.Tensor | None:  # [B * K, C, c, c] -> [B, K, C, c, c]
        return None if tensor is None else tensor.reshape(config.batch_size, count, *tensor.shape[1:])

    return {"logits": torch.from_numpy(np.stack(parts["logits"]))[:, :, None], "residual": per_crop(inputs.residual),
            "rgb": per_crop(inputs.rgb), "flow": per_crop(inputs.flow), "first": torch.tensor(parts["first"]),
            "initial": torch.from_numpy(np.stack(parts["initial"]))[:, None],
            "target": torch.from_numpy(np.stack(parts["target"]).astype(np.float32))}


def memory_input(previous: torch.Tensor, flow: torch.Tensor | None, first: torch.Tensor) -> torch.Tensor:
    """The memory channel of a frame: ``previous [B, 1, H, W]`` (probability of the frame before)
    warped by the frame's ``flow [B, 2, H, W]``, zero where ``first [B]`` (frame 0 has no past)."""
    return warp_previous(previous, flow) * (~first).to(previous.dtype).view(-1, 1, 1, 1)


def unrolled_logits(refiner: MaskRefiner, batch: dict) -> torch.Tensor:  # [B, c, c] refined logits of the last frame
    """Run each crop's K frames in order, each fed the refiner's own output for the frame before
    (as inference does); gradient flows through the last frame only."""
    count = batch["logits"].shape[1]
    previous = batch["initial"]
    for k in range(count):
        def frame(name: str) -> torch.Tensor | None:
            return None if batch[name] is None else batch[name][:, k]

        memory = memory_input(previous, frame("flow"), batch["first"][:, k]) if refiner.config.use_previous else None
        if k == count - 1:
            return refiner(frame("logits"), frame("residual"), frame("rgb"), memory)[:, 0]
        with torch.no_grad():
            previous = torch.sigmoid(refiner(frame("logits"), frame("residual"), frame("rgb"), memory))
    raise AssertionError("a batch has at least one frame")


def train_refiner(
    gmm: GMM,
    refiner_config: RefinerConfig,
    config: RefinerTrainConfig,
    loss_config: TrainConfig,
    train_sequences: Sequence[TrainingSequence],
    validate: Callable[[MaskRefiner], dict],
    log: Callable[[str], None] = print,
) -> dict:
    """Train a refiner on the frozen ``gmm``'s outputs, early-stopped on ``validate(refiner)["J"]``.

    Returns the checkpoint entry ``{"config", "train_config", "state_dict" (best), "metrics",
    "step", "best_step", "history"}``; validation J of the GMM alone is the first history entry
    (step 0: the zero-initialised refiner is the identity).
    """
    torch.manual_seed(config.seed)
    refiner = MaskRefiner(refiner_config)
    optimizer = torch.optim.AdamW(refiner.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: cosine_decay(s, config.steps))
    logits = {s.name: sequence_logits(gmm, s) for s in train_sequences}
    refiner.eval()
    metrics = {k: float(v) for k, v in validate(refiner).items()}
    history = [{"step": 0, "loss": float("nan"), **{f"val_{k}": v for k, v in metrics.items()}}]
    best = {"J": metrics["J"], "step": 0, "metrics": metrics, "state_dict": copy.deepcopy(refiner.state_dict())}
    log(f"refiner step 0 (GMM alone) val J {metrics['J']:.3f}")
    began, stale, window_losses = time.monotonic(), 0, []
    for step in range(1, config.steps + 1):
        refiner.train()
        batch = sample_crops(train_sequences, logits, refiner_config, config, step)
        loss = combined_loss(unrolled_logits(refiner, batch), batch["target"], loss_config)["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.step()
        window_losses.append(float(loss.detach()))
        if step % config.eval_every and step < config.steps:
            continue
        refiner.eval()
        metrics = {k: float(v) for k, v in validate(refiner).items()}
        history.append({"step": step, "loss": float(np.mean(window_losses)), **{f"val_{k}": v for k, v in metrics.items()}})
        window_losses = []
        if metrics["J"] > best["J"]:
            best, stale = {"J": metrics["J"], "step": step, "metrics": metrics,
                           "state_dict": copy.deepcopy(refiner.state_dict())}, 0
        else:
            stale += 1
        log(f"refiner step {step}/{config.steps} loss {history[-1]['loss']:.4f} val J {metrics['J']:.3f} "
            f"(best {best['J']:.3f} at {best['step']}, {time.monotonic() - began:.0f} s)")
        if stale >= config.patience:
            break
    return {"config": refiner_config.to_dict(), "train_config": asdict(config), "state_dict": best["state_dict"],
            "metrics": best["metrics"], "step": int(history[-1]["step"]), "best_step": int(best["step"]),
            "history": history}
