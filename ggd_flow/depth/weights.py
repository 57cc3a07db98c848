"""Where Depth Anything V2's official checkpoints are found, and loading them. Never downloaded, never random.

``depth.weights`` names the file; when it is null the official file name is looked up in the torch hub cache
(``$TORCH_HOME/hub/checkpoints``, where the features stage finds DINOv2's). A missing file stops the stage with a
message naming the file, its official source and where to put it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ggd_flow.config import torch_hub_dir
from ggd_flow.depth.config import DepthConfig
from ggd_flow.errors import CatalogError, InputDataError

if TYPE_CHECKING:  # torch stays out of this module's import time
    from ggd_flow.depth.depth_anything import DepthAnythingV2

HF_URL = "https://huggingface.co/depth-anything"
"""Where the authors publish the checkpoints (github.com/DepthAnything/Depth-Anything-V2 links them)."""
SIZE_NAMES = {"vits": "Small", "vitb": "Base", "vitl": "Large"}
LICENCES = {"vits": "Apache-2.0", "vitb": "CC-BY-NC-4.0", "vitl": "CC-BY-NC-4.0"}
"""The weights' licences as published: only the small model may be used commercially."""


def checkpoint_name(config: DepthConfig) -> str:
    """The official file name: ``depth_anything_v2_vits.pth`` or ``depth_anything_v2_metric_hypersim_vits.pth``."""
    kind = "" if config.head == "relative" else f"{config.head}_"
    return f"depth_anything_v2_{kind}{config.encoder}.pth"


def checkpoint_url(config: DepthConfig) -> str:
    """The official download of :func:`checkpoint_name` (Hugging Face)."""
    dataset = {"relative": "", "metric_hypersim": "Metric-Hypersim-", "metric_vkitti": "Metric-VKITTI-"}[config.head]
    return f"{HF_URL}/Depth-Anything-V2-{dataset}{SIZE_NAMES[config.encoder]}/resolve/main/{checkpoint_name(config)}"


def hub_checkpoints_dir() -> Path:
    """``torch.hub.get_dir() / "checkpoints"``, without importing torch (:func:`ggd_flow.config.torch_hub_dir`)."""
    return torch_hub_dir() / "checkpoints"


def weights_path(config: DepthConfig) -> Path:
    """Where the checkpoint of ``config`` is looked for (it may not exist: see :func:`missing_weights_message`)."""
    if config.weights is not None:
        return Path(config.weights).expanduser()
    return hub_checkpoints_dir() / checkpoint_name(config)


def missing_weights_message(config: DepthConfig) -> str | None:
    """None when the checkpoint is there; else what is missing, where it comes from and where to put it."""
    path = weights_path(config)
    if path.is_file():
        return None
    name, url = checkpoint_name(config), checkpoint_url(config)
    where = f"depth.weights is {path}, which is not a file" if config.weights is not None else f"it is not at {path}"
    return (
        f"the depth stage needs the official Depth Anything V2 checkpoint {name} (depth.encoder {config.encoder}, "
        f"depth.head {config.head}; weights licence {LICENCES[config.encoder]}), and {where}. Nothing is downloaded "
        f"here: get it from {url} (github.com/DepthAnything/Depth-Anything-V2 lists every checkpoint) and put it in "
        f"{hub_checkpoints_dir()} (or set $TORCH_HOME), or set depth.weights to the file's path"
    )


@dataclass
class DepthModel:
    """A loaded network and what is recorded about it next to its depth maps."""

    module: DepthAnythingV2
    """In eval mode, encoder folded for inference, at the configured device and precision."""
    weights_path: Path
    weights_sha256: str


def load_depth_model(config: DepthConfig) -> DepthModel:
    """Read and strictly load the checkpoint of ``config`` (refused with a clear message when absent or not the
    configured network's), folded and cast for ``config.precision`` on ``config.device``."""
    import torch

    from ggd_flow.depth.depth_anything import build_depth_anything_v2
    from ggd_flow.features import read_state_dict
    from ggd_flow.features.extract import for_inference, sha256_of_file

    problem = missing_weights_message(config)
    if problem:
        raise InputDataError(problem)
    if config.device == "cuda" and not torch.cuda.is_available():
        raise CatalogError("depth.device is cuda but torch sees no CUDA device; set depth.device=cpu")
    path = weights_path(config)
    state_dict = read_state_dict(path, f"Depth Anything V2 {config.encoder} {config.head}")
    model = build_depth_anything_v2(config.encoder, state_dict, config.metric_max_depth, source=str(path))
    return DepthModel(for_inference(model, config.precision, torch.device(config.device)), path, sha256_of_file(path))
