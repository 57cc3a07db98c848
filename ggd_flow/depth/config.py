"""The depth stage's settings (catalog block ``depth:``): one typed dataclass, importable without torch."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ggd_flow.config import config_from_dict
from ggd_flow.errors import CatalogError

ENCODERS = ("vits", "vitb", "vitl")
"""Depth Anything V2 sizes with published relative and metric checkpoints (ViT-S/B/L 14)."""
HEADS = ("relative", "metric_hypersim", "metric_vkitti")
"""Which checkpoint: relative (affine-invariant inverse depth) or metric, fine-tuned indoors (Hypersim) or outdoors
(Virtual KITTI 2)."""
METRIC_MAX_DEPTH = {"metric_hypersim": 20.0, "metric_vkitti": 80.0}
"""Metres the metric heads were fine-tuned with (the official ``max_depth``: the sigmoid's full scale)."""
PRECISIONS = ("fp32", "bf16")
"""fp32, or bf16 as the features stage's ``bf16`` (weights cast once, the whole network in bfloat16)."""


@dataclass(frozen=True)
class DepthConfig:
    """Depth Anything V2 over every frame (the ``depth`` stage), see docs/depth.md."""

    encoder: str = "vits"
    """Network size: vits (Apache-2.0 weights) | vitb | vitl (CC-BY-NC-4.0 weights)."""
    head: str = "relative"
    """Checkpoint kind: relative (inverse depth up to scale and shift) | metric_hypersim (indoor, metres) |
    metric_vkitti (outdoor, metres)."""
    weights: str | None = None
    """Path to the official checkpoint; None: its official file name in ``$TORCH_HOME/hub/checkpoints``."""
    max_depth: float | None = None
    """Metric heads: metres at the sigmoid's full scale; None: the value the checkpoint was trained with
    (20 hypersim, 80 vkitti). Must stay None for the relative head."""
    input_size: int | None = None
    """Side the shorter frame side is resized to (the official ``input_size``, 518 in its demo; the longer side keeps
    the aspect ratio, both rounded to multiples of 14, never below it); None: the frames' shorter side rounded down
    to a multiple of 14 (no upsampling: 238 for 240x320 frames)."""
    precision: str = "fp32"
    """fp32 | bf16 (weights and activations in bfloat16): faster only where the CPU has AMX or AVX512-BF16; emulated
    without them (2.6x slower than fp32 on this project's VM, docs/depth.md)."""
    batch_size: int = 4
    """Frames per forward pass (memory grows linearly with it: the head runs at the input's full resolution)."""
    device: str = "cpu"
    """cpu | cuda."""
    threads: int = 0
    """torch CPU threads (0: what the engine gives the worker)."""

    def __post_init__(self):
        choices = {"encoder": ENCODERS, "head": HEADS, "precision": PRECISIONS, "device": ("cpu", "cuda")}
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise CatalogError(f"depth.{key} is {getattr(self, key)!r}; use one of {list(allowed)}")
        for key, minimum in (("batch_size", 1), ("threads", 0), ("input_size", 14)):
            value = getattr(self, key)
            if key == "input_size" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
                raise CatalogError(f"depth.{key} is {value!r}; it must be a whole number >= {minimum}")
        if self.max_depth is not None:
            if self.head == "relative":
                raise CatalogError("depth.max_depth is set but depth.head is relative (no metric scale); set it to null")
            if isinstance(self.max_depth, bool) or not isinstance(self.max_depth, (int, float)) or not (
                math.isfinite(self.max_depth) and self.max_depth > 0
            ):
                raise CatalogError(f"depth.max_depth is {self.max_depth!r}; use null or a number of metres > 0")
        if self.weights is not None and (not isinstance(self.weights, str) or not self.weights):
            raise CatalogError(f"depth.weights is {self.weights!r}; use null or the path to the checkpoint")

    @property
    def metric_max_depth(self) -> float | None:
        """Metres of the metric head's full scale; None for the relative head."""
        if self.head == "relative":
            return None
        return float(self.max_depth) if self.max_depth is not None else METRIC_MAX_DEPTH[self.head]

    @classmethod
    def from_params(cls, params: dict) -> "DepthConfig":
        """Build from the catalog's ``depth:`` block; unknown keys are an error naming them."""
        return config_from_dict(cls, params, "params.depth")
