"""GMM inference: checkpoint dict -> model, compatibility checks, causal per-sequence prediction.

``predict_sequence`` streams a sequence frame by frame through ``GMMStream``, so the mask of
frame t depends on frames <= t only, then upsamples bilinearly to the frame size, refines the
logits at pixel level when the checkpoint has a refiner (``refine``), applies the sigmoid and
binarises (Otsu per frame, nothing-moves rule, disk dilation; see ``postprocess``).
"""

from __future__ import annotations

from typing import Iterable, Iterator, NamedTuple

import numpy as np
import torch

from ggd_flow.errors import GGDError, InputDataError
from ggd_flow.metrics.masks import jaccard
from ggd_flow.motion.gmm import GMM, GMMConfig, stream_logits
from ggd_flow.motion.postprocess import binarize
from ggd_flow.motion.refine import MaskRefiner, RefinerConfig, pixel_inputs
from ggd_flow.motion.train import CHECKPOINT_FORMAT, TrainingSequence, upsample_logits


class ModelMismatchError(GGDError):
    """A GMM checkpoint does not fit the features (backbone, channels, patch size) or cue it is given."""


def load_gmm(checkpoint: dict, source: str) -> GMM:
    """The model stored in ``checkpoint`` (a dict from ``torch.load(..., weights_only=True)``), in eval mode."""
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise ModelMismatchError(
            f"{source} is not a ggd-flow GMM checkpoint (format {CHECKPOINT_FORMAT!r}); "
            "train one with `ggd-flow run --stage gmm_train` or use masks.model=shipped"
        )
    try:
        config = GMMConfig.from_dict(checkpoint["config"])
    except (KeyError, TypeError, ValueError) as error:
        raise ModelMismatchError(f"{source}: unreadable GMM config ({error}); retrain the model") from error
    model = GMM(config)
    model.load_state_dict(checkpoint["state_dict"])
    return model.eval()


def check_compatible(
    checkpoint: dict, source: str, backbone: str, feature_dim: int, patch_size: int, cue_available: bool
) -> None:
    """Refuse features the model was not trained for, naming the checkpoint and the mismatch."""
    trained_backbone = checkpoint.get("backbone")
    config = checkpoint.get("config", {})
    problems = []
    if trained_backbone != backbone:
        problems.append(f"it was trained on '{trained_backbone}' features but the features are '{backbone}'")
    if config.get("feature_dim") != feature_dim:
        problems.append(f"it expects {config.get('feature_dim')} feature channels, the features have {feature_dim}")
    if checkpoint.get("patch_size") != patch_size:
        problems.append(f"it was trained on a {checkpoint.get('patch_size')}-pixel patch grid, the features use {patch_size}")
    if config.get("cue_channels", 0) and not cue_available:
        problems.append("it needs the motion cue (the flow stage's 03_flow artifact), which is absent")
    if problems:
        raise ModelMismatchError(
            f"GMM checkpoint {source} does not fit these inputs: " + "; ".join(problems)
            + ". Train a model for them (`ggd-flow run --stage gmm_train` and masks.model=trained) "
            "or set features.backbone / features.patch_size to what the model was trained with."
        )


class FramePrediction(NamedTuple):
    """One frame's output: ``prob [H, W] float32`` in [0, 1] and ``mask [H, W] bool``."""

    prob: np.ndarray
    mask: np.ndarray


def load_refiner(checkpoint: dict, source: str) -> MaskRefiner | None:
    """The pixel refiner stored with the GMM in ``checkpoint``, in eval mode; None if it has none."""
    entry = checkpoint.get("refiner")
    if entry is None:
        return None
    try:
        refiner = MaskRefiner(RefinerConfig.from_dict(entry["config"]))
        refiner.load_state_dict(entry["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        raise ModelMismatchError(f"{source}: unreadable pixel refiner ({error}); retrain the model") from error
    return refiner.eval()


def predict_sequence(
    model: GMM,
    features: Iterable[np.ndarray],  # yields [H', W', C] per frame, in order
    cues: Iterable[np.ndarray] | None,  # yields [H', W', K] per frame, or None for a features-only model
    frame_hw: tuple[int, int],
    dilation_radius: int,
    refiner: MaskRefiner | None = None,
    frames: Iterable[np.ndarray] | None = None,  # yields [H, W, 3] uint8 RGB per frame (refiner only)
    residuals: Iterable[np.ndarray] | None = None,  # yields [H, W, 2] residual pixels per frame (refiner only)
) -> Iterator[FramePrediction]:
    """Causal prediction: frame t's output is yielded before frame t+1 is read. With ``refiner``,
    frame t's upsampled logits are refined with frame t's RGB and residual before the sigmoid."""
    if refiner is not None and ((refiner.config.use_rgb and frames is None) or (refiner.config.use_residual and residuals is None)):
        raise ValueError("this model's pixel refiner needs the RGB frames and the flow residual")
    frame_iter = iter(frames) if refiner is not None and refiner.config.use_rgb else None
    residual_iter = iter(residuals) if refiner is not None and refiner.config.use_residual else None
    for index, logits in enumerate(stream_logits(model, features, cues)):
        upsampled = upsample_logits(logits[None].float(), tuple(frame_hw))  # [1, H, W]
        if refiner is not None:
            try:
                frame = None if frame_iter is None else np.asarray(next(frame_iter))[None]
                residual = None if residual_iter is None else np.asarray(next(residual_iter))[None]
            except StopIteration:
                raise InputDataError(f"the frames or the flow residual end before frame {index}; the refiner "
                                     "needs both for every frame (rerun ingest and flow)", frame=index) from None
            residual_t, rgb_t = pixel_inputs(refiner.config, frame, residual)
            with torch.no_grad():
                upsampled = refiner(upsampled[:, None], residual_t, rgb_t)[:, 0]
        prob = torch.sigmoid(upsampled[0]).numpy()
        yield FramePrediction(prob, binarize(prob, dilation_radius))


def predict_training_sequence(
    model: GMM, sequence: TrainingSequence, dilation_radius: int, refiner: MaskRefiner | None = None
) -> Iterator[FramePrediction]:
    """:func:`predict_sequence` over a :class:`TrainingSequence` (its cue only if the model uses one,
    its frames and residual only with a refiner), at the size of its ground-truth masks."""
    cues = sequence.per_frame("cue") if model.config.cue_channels else None
    return predict_sequence(model, sequence.per_frame("features"), cues, tuple(sequence.masks.shape[1:]),
                            dilation_radius, refiner, sequence.per_frame("frames"), sequence.per_frame("residual"))


def evaluate_gmm(
    model: GMM, sequences: Iterable[TrainingSequence], dilation_radius: int, refiner: MaskRefiner | None = None
) -> dict[str, float]:
    """Validation J: mean over sequences of the per-frame IoU (both empty = 1) of the causal masks."""
    per_sequence = []
    for sequence in sequences:
        scores = [
            jaccard(prediction.mask, np.asarray(sequence.masks[i], bool))
            for i, prediction in enumerate(predict_training_sequence(model, sequence, dilation_radius, refiner))
        ]
        per_sequence.append(float(np.mean(scores)))
    return {"J": float(np.mean(per_sequence)) if per_sequence else 0.0}
