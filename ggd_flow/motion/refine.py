"""Pixel-level mask refiner: sharpens the GMM's upsampled patch logits with the frame and the dense
motion residual (beyond the paper; docs/gmm.md, "Pixel refiner").

The GMM predicts one logit per 14-pixel patch, so its upsampled map cannot follow an object's
outline: even the ground truth pooled to that grid caps J well below 1 (``benchmarks/grid_oracle.py``).
The refiner is a small fully convolutional network at frame resolution over

* the GMM's logits, bilinearly upsampled (``[B, 1, H, W]``),
* the ego-motion residual of the flow stage in cue units (``[B, 2, H, W]``), log-compressed, plus its
  magnitude divided by the frame's mean magnitude (as the GMM's cue encoding),
* the RGB frame in [0, 1] (``[B, 3, H, W]``), centred,

and outputs ``logits + delta``. The last layer starts at zero, so an untrained refiner is the
identity. Dilated 3x3 convolutions give it a receptive field of about 30 pixels: enough to snap a
boundary to an image edge or a residual edge, too little to learn what the objects look like.
Causal like the GMM: frame t's output uses frame t's inputs and the GMM's output for frame t only.
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from typing import Callable, Sequence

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

    def __post_init__(self) -> None:
        object.__setattr__(self, "dilations", tuple(int(d) for d in self.dilations))
        if self.width < 1 or not self.dilations or min(self.dilations) < 1:
            raise ValueError(f"refiner width must be >= 1 and dilations non-empty and >= 1, got {self}")

    @property
    def in_channels(self) -> int:
        return 1 + (RESIDUAL_CHANNELS + 1) * self.use_residual + RGB_CHANNELS * self.use_rgb

    def to_dict(self) -> dict:
        return {**asdict(self), "dilations": list(self.dilations)}

    @classmethod
    def from_dict(cls, values: dict) -> "RefinerConfig":
        return config_from_dict(cls, values, "the refiner config", error=ValueError)


def encode_residual(residual: torch.Tensor) -> torch.Tensor:
    """``residual: [B, 2, H, W]`` cue units -> ``[B, 3, H, W]``: ``sign(r) log(1 + |r|)`` and the
    magnitude over the frame's mean magnitude (a fast camera's leftover is not a mover)."""
    magnitude = residual.norm(dim=1, keepdim=True)
    relative = magnitude / (magnitude.mean(dim=(2, 3), keepdim=True) + 0.05)
    return torch.cat([torch.sign(residual) * torch.log1p(residual.abs()), relative], dim=1)


class MaskRefiner(nn.Module):
    """``forward(logits [B,1,H,W], residual [B,2,H,W] | None, rgb [B,3,H,W] | None) -> logits [B,1,H,W]``."""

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

    def inputs(self, logits: torch.Tensor, residual: torch.Tensor | None, rgb: torch.Tensor | None) -> torch.Tensor:
        """The stacked input channels ``[B, in_channels, H, W]``, shapes checked."""
        assert logits.ndim == 4 and logits.shape[1] == 1, f"logits must be [B, 1, H, W], got {tuple(logits.shape)}"
        channels = [logits]
        for name, tensor, used, count in (
            ("residual", residual, self.config.use_residual, RESIDUAL_CHANNELS),
            ("rgb", rgb, self.config.use_rgb, RGB_CHANNELS),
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
    ) -> torch.Tensor:  # [B, 1, H, W] refined logits
        x = self.inputs(logits, residual, rgb)
        hidden = F.relu(self.inp(x))
        for block in self.blocks:
            hidden = hidden + F.relu(block(hidden))
        return logits + self.out(hidden)


def pixel_inputs(
    config: RefinerConfig,
    frames: np.ndarray | None,  # [B, H, W, 3] uint8 RGB
    residual: np.ndarray | None,  # [B, H, W, 2] ego-motion residual in pixels (03_flow ``residual``)
) -> tuple[torch.Tensor | None, torch.Tensor | None]:  # residual [B, 2, H, W] cue units, rgb [B, 3, H, W] in [0, 1]
    """The refiner's frame inputs as tensors, only those ``config`` uses (one conversion for
    training and inference)."""
    residual_t = rgb_t = None
    if config.use_residual:
        if residual is None:
            raise ValueError("this refiner needs the flow stage's dense residual")
        residual_t = torch.from_numpy(np.asarray(residual, np.float32) / cue_scale(residual.shape[1:3])).permute(0, 3, 1, 2)
    if config.use_rgb:
        if frames is None:
            raise ValueError("this refiner needs the RGB frames")
        rgb_t = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    return residual_t, rgb_t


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
    seed: int = 0
    """Seed of initialisation and of every crop drawn."""

    def __post_init__(self) -> None:
        require_numbers(self, "gmm.refiner_training")
        if min(self.steps, self.batch_size, self.crop, self.eval_every) < 1:
            raise CatalogError("gmm.refiner_training: steps, batch_size, crop and eval_every must be >= 1")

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
    """Step ``step``'s batch: ``logits [B, 1, c, c]`` (upsampled GMM logits), ``residual``, ``rgb``
    and ``target [B, c, c]``, crops at random frames of one sequence (a batch shares a frame size)."""
    rng = np.random.default_rng([config.seed, step])
    logit_rng = np.random.default_rng([config.seed, step, 1])  # separate: the noise settings do not move the crops
    sequence = draw_sequence(sequences, config.toy_fraction, rng)
    height, width = sequence.masks.shape[1:]
    crop_h, crop_w = min(config.crop, height), min(config.crop, width)
    parts: dict[str, list] = {"logits": [], "frames": [], "residual": [], "target": []}
    for _ in range(config.batch_size):
        t = int(rng.integers(0, len(sequence)))
        top, left = int(rng.integers(0, height - crop_h + 1)), int(rng.integers(0, width - crop_w + 1))
        window = (slice(top, top + crop_h), slice(left, left + crop_w))
        patch_logits = logits[sequence.name][t] * np.exp(logit_rng.uniform(-config.logit_scale, config.logit_scale))
        patch_logits = patch_logits + logit_rng.normal(0.0, config.logit_noise, patch_logits.shape)
        upsampled = upsample_logits(torch.from_numpy(patch_logits.astype(np.float32)[None]), (height, width))[0]
        flip = rng.random() < config.flip_prob
        for name, array in (("logits", upsampled.numpy()), ("target", np.asarray(sequence.masks[t], np.float32)),
                            ("frames", None if sequence.frames is None else np.asarray(sequence.frames[t])),
                            ("residual", None if sequence.residual is None else np.asarray(sequence.residual[t], np.float32))):
            if array is None:
                parts[name].append(None)
                continue
            array = array[window]
            if flip:
                array = array[:, ::-1].copy()
                if name == "residual":
                    array[..., 0] = -array[..., 0]
            parts[name].append(array)
    frames = None if parts["frames"][0] is None else np.stack(parts["frames"])
    residual = None if parts["residual"][0] is None else np.stack(parts["residual"])
    residual_t, rgb_t = pixel_inputs(refiner_config, frames, residual)
    return {"logits": torch.from_numpy(np.stack(parts["logits"]))[:, None], "residual": residual_t, "rgb": rgb_t,
            "target": torch.from_numpy(np.stack(parts["target"]))}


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
        refined = refiner(batch["logits"], batch["residual"], batch["rgb"])[:, 0]
        loss = combined_loss(refined, batch["target"], loss_config)["total"]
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
