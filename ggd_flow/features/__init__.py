"""Per-patch image features: DINOv2 (``dinov2``), ALIKE (``alike``), the patch grid they share
(``grid``) and batched extraction by backbone name (``extract``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pathlib import Path

    from torch import nn


def read_state_dict(path: "Path", name: str) -> dict:
    """The state dict stored in checkpoint ``path`` of network ``name``, read on the CPU without unpickling code;
    an :class:`~ggd_flow.errors.InputDataError` naming the file when it is unreadable or holds something else."""
    import torch

    from ggd_flow.errors import InputDataError

    try:
        state_dict = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for a corrupt or non-checkpoint file
        raise InputDataError(f"cannot read the {name} checkpoint {path} ({error}); replace the file") from error
    if not isinstance(state_dict, dict):
        raise InputDataError(f"{path} holds a {type(state_dict).__name__}, not a state_dict; use the official {name} checkpoint")
    return state_dict


def load_state_dict_strict(model: "nn.Module", state_dict: dict, source: str, setting: str = "features.backbone") -> None:
    """Load ``state_dict`` into ``model`` with ``strict=True`` semantics, raising an
    :class:`~ggd_flow.errors.InputDataError` that lists every missing, unexpected and mis-shaped key
    (torch's own error stops at the first size mismatch and does not say what to do); ``setting`` names the
    parameters that choose the architecture, for the message."""
    from ggd_flow.errors import InputDataError

    expected = model.state_dict()
    missing = [key for key in expected if key not in state_dict]
    unexpected = [key for key in state_dict if key not in expected]
    mis_shaped = [
        f"{key} (checkpoint {list(state_dict[key].shape)}, model {list(expected[key].shape)})"
        for key in expected
        if key in state_dict and tuple(state_dict[key].shape) != tuple(expected[key].shape)
    ]
    problems = [
        f"{label} ({len(keys)}): {', '.join(keys[:12])}{' ...' if len(keys) > 12 else ''}"
        for label, keys in (("missing keys", missing), ("unexpected keys", unexpected), ("wrong shapes", mis_shaped))
        if keys
    ]
    if problems:
        raise InputDataError(
            f"checkpoint {source} does not fit the {type(model).__name__} it was loaded for: "
            + "; ".join(problems)
            + f". Check that the file is the official checkpoint of the configured network ({setting})."
        )
    model.load_state_dict(state_dict, strict=True)
