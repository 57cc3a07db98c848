"""Backbones by name, their weights, and batched extraction of patch features from uint8 frames.

Every backbone gives one feature vector per ``p x p`` patch of the frame resized to
:func:`~ggd_flow.features.grid.feature_input_size` (see ``grid.py``), so what comes out is
``[B, H', W', C]`` whichever network made it:

* ``dinov2_*``: the normed patch tokens of the last block (ImageNet-normalised input); ``p`` must
  be the model's patch size, 14.
* ``alike-*``: the ALIKE descriptors averaged over each patch, then L2-normalised
  (:meth:`~ggd_flow.features.alike.ALike.patch_descriptors`); RGB input in [0, 1].

Weights are never downloaded and never left random: ``alike-n`` ships inside the package; any
other network needs ``weights`` (a path) or, for DINOv2, the official file in the torch hub cache
(``$TORCH_HOME/hub/checkpoints``). A missing file raises an error that says which file and where.
"""

from __future__ import annotations

import contextlib
import hashlib
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from ggd_flow.config import config_from_dict
from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.features import read_state_dict
from ggd_flow.features.alike import ALIKE_CHANNELS, build_alike
from ggd_flow.features.dinov2 import DINOV2_MODELS, IMAGENET_MEAN, IMAGENET_STD, build_dinov2
from ggd_flow.features.grid import feature_input_size, patch_grid_shape

SHIPPED_WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
"""ALIKE weights shipped with the package (BSD-3, licence next to them)."""

DINOV2_URL = "https://dl.fbaipublicfiles.com/dinov2"
ALIKE_URL = "https://github.com/Shiaoming/ALIKE (folder models/)"

BACKBONE_NAMES = tuple(ALIKE_CHANNELS) + tuple(DINOV2_MODELS)

PRECISIONS = ("fp32", "bf16-autocast", "bf16")
"""See :attr:`FeatureConfig.precision`."""


@dataclass(frozen=True)
class FeatureConfig:
    """Parameters of the features stage (catalog ``params.features``)."""

    backbone: str = "alike-n"
    """Network: ``alike-n`` (shipped), ``alike-t``/``alike-l`` (need ``weights``) or a DINOv2 name
    (``dinov2_vits14``, ``dinov2_vits14_reg``, ``dinov2_vitb14[_reg]``, ``dinov2_vitl14[_reg]``)."""
    weights: str | None = None
    """Path to the network's checkpoint; None: the shipped file (ALIKE-n) or the torch hub cache (DINOv2)."""
    patch_size: int = 14
    """Stride of the patch grid in resized-image pixels (DINOv2 requires its own, 14)."""
    batch_size: int | None = None
    """Frames per forward pass (memory grows linearly with it); None: :func:`default_batch_size`,
    which depends on the backbone and the input size (8 for ALIKE; 16 frames at 240x320 for ViT-S/14)."""
    threads: int = 0
    """Torch CPU threads; 0 uses what the engine gives the worker."""
    precision: str = "fp32"
    """``fp32``; ``bf16-autocast`` (torch autocast: matrix products and convolutions in bfloat16,
    norms and softmax in float32); or ``bf16`` (weights cast once, the whole network in bfloat16:
    fastest, no per-call weight casts). bfloat16 pays off on CPUs with AMX or AVX512-BF16."""
    device: str = "cpu"
    """``cpu`` or ``cuda`` (an error when CUDA is not available)."""
    compile: bool = False
    """Run the network through ``torch.compile`` (inductor, weights frozen), which fuses the
    memory-bound norms, activations and residual adds into the matrix products: 1.2x faster
    for ViT-S/14 in bf16 on this project's CPU. Needs a C++ compiler and a one-off compile of
    10-40 s per process; batches are padded to ``batch_size`` so it compiles once. Features
    differ from the eager ones at rounding level, so changing it re-runs the stage."""

    @classmethod
    def from_params(cls, params: dict) -> "FeatureConfig":
        config = config_from_dict(cls, params, "params.features")
        if config.backbone not in BACKBONE_NAMES:
            raise CatalogError(f"features.backbone is '{config.backbone}'; choose one of {list(BACKBONE_NAMES)}")
        if config.precision not in PRECISIONS:
            raise CatalogError(f"features.precision is '{config.precision}'; choose one of {list(PRECISIONS)}")
        if not isinstance(config.compile, bool):
            raise CatalogError(f"features.compile must be true or false, got {config.compile!r}")
        if config.device not in ("cpu", "cuda"):
            raise CatalogError(f"features.device is '{config.device}'; use cpu or cuda")
        for name in ("patch_size", "batch_size"):
            value = getattr(config, name)
            if value is None and name == "batch_size":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise CatalogError(f"features.{name} must be a positive integer, got {value!r}")
        if config.backbone in DINOV2_MODELS and config.patch_size != DINOV2_MODELS[config.backbone][0].patch_size:
            raise CatalogError(
                f"features.patch_size is {config.patch_size} but {config.backbone} has "
                f"{DINOV2_MODELS[config.backbone][0].patch_size}-pixel patches; set features.patch_size to that"
            )
        return config

    def frames_per_batch(self, frame_size: tuple[int, int]) -> int:
        """``batch_size``, or :func:`default_batch_size` for frames of ``frame_size`` (H, W) when it is None."""
        if self.batch_size is not None:
            return self.batch_size
        return default_batch_size(self.backbone, patch_grid_shape(frame_size, self.patch_size))


DINOV2_BATCH_ELEMENTS = 2_400_000
"""Size of a DINOv2 batch's residual stream, frames x tokens x width, when ``features.batch_size``
is null. Measured here (docs/features.md, "Batch size"): ViT-S/14 at 224x294 (337 tokens) runs
4-9 % faster in bf16 with 16 frames than with 8; at 384x512 (973 tokens) 4-8 frames are equal and
16 are 20-25 % slower (12: 4 % compiled, 25 % eager); ViT-B/14 at 240x320 is 2-5 % slower with 16
frames than with 8. Larger matrix products help until a batch's activations leave the cache."""


def default_batch_size(backbone: str, patch_grid: tuple[int, int]) -> int:
    """Frames per forward pass when ``features.batch_size`` is null. DINOv2: as many frames as fit
    :data:`DINOV2_BATCH_ELEMENTS`, at most 16 (ViT-S/14: 16 at 224x294 and 240x320, 6 at
    384x512; ViT-B/14: 8 at 240x320). ALIKE: 8, as its full-resolution layers are memory-bound
    and slow down once a batch leaves the cache (16 frames: up to 15 % slower at 240x320)."""
    if backbone not in DINOV2_MODELS:
        return 8
    tokens = patch_grid[0] * patch_grid[1] + 1  # the patches and the class token
    return max(1, min(16, DINOV2_BATCH_ELEMENTS // (tokens * DINOV2_MODELS[backbone][0].embed_dim)))


@dataclass
class Backbone:
    """A loaded network and what is recorded about it next to its features."""

    name: str
    module: torch.nn.Module
    weights_path: Path
    weights_sha256: str
    feature_dim: int
    device: torch.device
    precision: str = "fp32"
    """One of :data:`PRECISIONS`; with ``bf16`` the module's weights are already bfloat16."""
    compiled_forward: Callable | None = None
    """:meth:`network_forward` under ``torch.compile`` (see :func:`compile_backbone`), else None."""
    compiled_batch: int = 0
    """The batch size the compiled graph is specialised to; smaller batches are padded to it."""

    @property
    def is_dinov2(self) -> bool:
        return self.name in DINOV2_MODELS

    @property
    def normalisation(self) -> dict:
        """How the input is normalised and what the output is (stored as an attribute)."""
        if self.is_dinov2:
            return {"input": "rgb / 255, then (x - mean) / std", "mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD),
                    "output": "final LayerNorm of the last block's patch tokens"}
        return {"input": "rgb / 255", "output": "L2-normalised mean of the unnormalised ALIKE descriptors over each patch"}

    def patch_features(self, images: torch.Tensor, patch_size: int) -> torch.Tensor:
        """``images [B, 3, H, W]`` RGB in [0, 1] (H, W multiples of ``patch_size``) -> ``[B, C, H/p, W/p]``."""
        if self.compiled_forward is None:
            return self.network_forward(images, patch_size)
        count = len(images)
        assert count <= self.compiled_batch, f"batch of {count} frames, compiled for {self.compiled_batch}"
        import torch._inductor.config as inductor_config  # not loaded by `import torch`

        try:
            # Freezing (weights as constants, prepacked for oneDNN) is most of the gain; the config
            # is read when the graph compiles, on the first call.
            with inductor_config.patch(freezing=True):
                # One memory layout for every batch: a stride change would recompile.
                if count < self.compiled_batch:
                    images = torch.cat([images, images[-1:].expand(self.compiled_batch - count, *images.shape[1:])])
                batch = images.contiguous()
                features = self.compiled_forward(batch, patch_size)
        except Exception as error:  # inductor raises many types (no compiler, failed build)
            raise CatalogError(
                f"features.compile: torch.compile of {self.name} failed ({type(error).__name__}: {error}); it needs "
                "a working C++ compiler (g++ or clang on PATH, or $CXX); set features.compile=false to run eagerly"
            ) from error
        return features[:count]

    def network_forward(self, images: torch.Tensor, patch_size: int) -> torch.Tensor:
        """The input normalisation and the network: ``images [B, 3, H, W]`` float32 RGB in [0, 1]
        -> ``[B, C, H/p, W/p]``. Under ``torch.compile`` the normalisation and the cast fuse into
        one pass over the batch."""
        if self.is_dinov2:
            mean = torch.tensor(IMAGENET_MEAN, device=images.device).view(1, 3, 1, 1)
            std = torch.tensor(IMAGENET_STD, device=images.device).view(1, 3, 1, 1)
            images = (images - mean) / std
        if self.precision == "bf16":
            images = images.to(torch.bfloat16)  # after the normalisation, which float32 keeps exact
        return self.module(images) if self.is_dinov2 else self.module.patch_descriptors(images, patch_size)


def compile_backbone(backbone: Backbone, batch_size: int) -> Backbone:
    """``backbone`` with its network under ``torch.compile`` for batches of up to ``batch_size``
    frames (static shapes: each new input size compiles once more)."""
    # Every backbone and input size is one more entry in the cache of the same function; past
    # dynamo's default limit (8) it would silently run eagerly in a worker that has seen many.
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, 64)
    return replace(backbone, compiled_forward=torch.compile(backbone.network_forward, dynamic=False),
                   compiled_batch=batch_size)


def resolve_weights(backbone: str, weights: str | Path | None, hub_dir: Path | None = None) -> Path:
    """The checkpoint file for ``backbone``: ``weights`` if given, else the shipped ALIKE-n, else
    DINOv2's official file in ``hub_dir/checkpoints`` (default: ``torch.hub.get_dir()``, which follows
    ``$TORCH_HOME``). Raises InputDataError naming the file that is needed and where to put it."""
    if weights is not None:
        path = Path(weights).expanduser()
        if not path.is_file():
            raise InputDataError(f"features.weights is {path}, which is not a file; point it at the {backbone} checkpoint")
        return path
    if backbone in ALIKE_CHANNELS:
        path = SHIPPED_WEIGHTS_DIR / f"{backbone}.pth"
        if not path.is_file():
            raise InputDataError(
                f"backbone {backbone} is not shipped (only alike-n is); get {backbone}.pth from {ALIKE_URL} "
                "and set features.weights to its path"
            )
        return path
    file_name = DINOV2_MODELS[backbone][1]
    checkpoints = Path(hub_dir if hub_dir is not None else torch.hub.get_dir()) / "checkpoints"
    path = checkpoints / file_name
    if not path.is_file():
        model_dir = backbone.removesuffix("_reg")
        raise InputDataError(
            f"backbone {backbone} needs its official weights {file_name}, which are not at {path}. Download "
            f"{DINOV2_URL}/{model_dir}/{file_name} and put it in {checkpoints} (or set $TORCH_HOME), or set "
            "features.weights to the file's path; features.backbone=alike-n needs no download"
        )
    return path


def sha256_of_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def load_backbone(
    name: str, weights: str | Path | None = None, device: str = "cpu", hub_dir: Path | None = None, precision: str = "fp32"
) -> Backbone:
    """Resolve, read and strictly load the weights of backbone ``name`` (see :func:`resolve_weights`);
    the module returned is folded for inference (BatchNorms, LayerScales) and cast for ``precision``."""
    if name not in BACKBONE_NAMES:
        raise CatalogError(f"unknown backbone '{name}'; choose one of {list(BACKBONE_NAMES)}")
    if precision not in PRECISIONS:
        raise CatalogError(f"unknown precision '{precision}'; choose one of {list(PRECISIONS)}")
    if device == "cuda" and not torch.cuda.is_available():
        raise CatalogError("features.device is cuda but torch sees no CUDA device; set features.device=cpu")
    path = resolve_weights(name, weights, hub_dir)
    state_dict = read_state_dict(path, name)
    if name in DINOV2_MODELS:
        config = DINOV2_MODELS[name][0]
        module = build_dinov2(asdict(config), state_dict, source=str(path))
        feature_dim = config.embed_dim
    else:
        module = build_alike(name, state_dict, source=str(path))
        feature_dim = module.dim
    torch_device = torch.device(device)
    return Backbone(name, for_inference(module, precision, torch_device), path, sha256_of_file(path), feature_dim,
                    torch_device, precision)


def for_inference(module: torch.nn.Module, precision: str, device: torch.device) -> torch.nn.Module:
    """A backbone as extraction runs it: normalisations folded (``fused_for_inference``), on
    ``device``, with bfloat16 weights for ``precision="bf16"``."""
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    return module.fused_for_inference().to(device, dtype)


def frames_to_input(frames: np.ndarray, patch_size: int) -> torch.Tensor:
    """``frames [B, H, W, 3]`` uint8 RGB -> ``[B, 3, H_in, W_in]`` float32 in [0, 1], resized
    bilinearly to :func:`feature_input_size` (which trims less than one patch per side, too little
    a shrink to need antialiasing)."""
    assert frames.ndim == 4 and frames.shape[-1] == 3 and frames.dtype == np.uint8, (
        f"frames must be [B, H, W, 3] uint8, got {frames.shape} {frames.dtype}"
    )
    images = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    size = feature_input_size(frames.shape[1:3], patch_size)
    if size == tuple(frames.shape[1:3]):
        return images
    return F.interpolate(images, size=size, mode="bilinear", align_corners=False)


def extract_patch_features(backbone: Backbone, frames: np.ndarray, patch_size: int) -> np.ndarray:
    """``frames [B, H, W, 3]`` uint8 RGB -> patch features ``[B, H', W', C]`` float32 with
    ``(H', W') = patch_grid_shape((H, W), patch_size)``, at the backbone's precision."""
    images = frames_to_input(frames, patch_size).to(backbone.device)
    autocast = (
        torch.autocast(backbone.device.type, dtype=torch.bfloat16)
        if backbone.precision == "bf16-autocast"
        else contextlib.nullcontext()
    )
    with torch.inference_mode(), autocast:
        features = backbone.patch_features(images, patch_size)
    grid = patch_grid_shape(frames.shape[1:3], patch_size)
    assert tuple(features.shape) == (len(frames), backbone.feature_dim, *grid), f"features {tuple(features.shape)}"
    return features.float().permute(0, 2, 3, 1).cpu().numpy()
