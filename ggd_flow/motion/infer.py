"""GMM inference: checkpoint dict -> model, compatibility checks, causal per-sequence prediction.

``predict_sequence`` streams a sequence frame by frame through ``GMMStream``, so the mask of
frame t depends on frames <= t only, then upsamples bilinearly to the frame size, refines the
logits at pixel level when the checkpoint has a refiner (``refine``; with its memory input, from
its own output of the frame before), applies the sigmoid and
binarises (Otsu per frame, nothing-moves rule, disk dilation; see ``postprocess``); everything after
the GMM is ``decode_logits``, which takes any stream of patch logits.
``predict_stored_sequence`` is the same over a sequence's stored artifacts (the masks stage), and
``evaluate_gmm`` the validation scores (J, boundary F, their mean) that training early-stops on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Iterator, Mapping, NamedTuple

import numpy as np
import torch

from ggd_flow.errors import GGDError, InputDataError
from ggd_flow.metrics.masks import boundary_f_measure, dilate, jaccard
from ggd_flow.motion.gmm import GMM, GMMConfig, stream_logits, upsample_logits
from ggd_flow.motion.masks import QUEUE_PADDINGS
from ggd_flow.motion.postprocess import binarize, moving_threshold, regions_touching
from ggd_flow.motion.refine import MaskRefiner, RefinerConfig, memory_input, pixel_inputs
from ggd_flow.motion.train import CHECKPOINT_FORMAT
from ggd_flow.motion.training_data import TrainingSequence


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


@dataclass(frozen=True)
class InferenceOptions:
    """How a checkpoint runs beyond its weights. The defaults are the path every model was trained
    and early-stopped on; the masks stage takes its own from the catalog (``MasksConfig``)."""

    queue_padding: str = "zeros"
    """What the queue holds before the sequence start: "zeros" (training) or "first" (frame 0, see ``GMMStream``)."""
    refiner_reach: int | None = None
    """Pixels: the refined mask is limited to the GMM's own mask (its upsampled probability through
    Otsu and the nothing-moves rule) dilated by this much, so a frame the GMM finds static stays
    empty and the refiner moves outlines without adding regions; None: the refiner is unconstrained."""
    refiner_regions: bool = False
    """With a reach: keep every connected region of the refined mask that reaches into that support
    whole, so the refiner may grow a region the GMM found out to the object's outline (a large mover
    the patch grid covers only in part) but still adds no region of its own."""

    def __post_init__(self) -> None:
        if self.queue_padding not in QUEUE_PADDINGS:
            raise ValueError(f"queue_padding is {self.queue_padding!r}; use one of {list(QUEUE_PADDINGS)}")
        if self.refiner_reach is not None and self.refiner_reach < 0:
            raise ValueError(f"refiner_reach must be None or >= 0 pixels, got {self.refiner_reach}")


class FramePrediction(NamedTuple):
    """One frame's output: ``prob [H, W] float32`` in [0, 1] and ``mask [H, W] bool``; ``support
    [H, W] bool`` is where the refined mask may be (the GMM's own mask dilated by the refiner reach),
    None when nothing restricts it (no refiner, or no reach)."""

    prob: np.ndarray
    mask: np.ndarray
    support: np.ndarray | None = None


def decide_mask(
    prob: np.ndarray,  # [H, W] float32 in [0, 1]
    dilation_radius: int,
    support: np.ndarray | None,  # [H, W] bool, or None
    regions: bool,
) -> np.ndarray:  # [H, W] bool
    """The mask of ``prob``: Otsu, the nothing-moves rule and dilation (``binarize``), then kept within
    ``support`` (with ``regions``: each connected region that reaches into it, whole)."""
    mask = binarize(prob, dilation_radius)
    if support is None:
        return mask
    return regions_touching(mask, support) if regions else mask & support


def load_refiner(checkpoint: dict, source: str) -> MaskRefiner | None:
    """The pixel refiner stored with the GMM in ``checkpoint``, in eval mode; None if it has none."""
    entry = checkpoint.get("refiner")
    if entry is None:
        return None
    try:
        # Refiners saved before the memory input existed have none.
        refiner = MaskRefiner(RefinerConfig.from_dict({"use_previous": False, **entry["config"]}))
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
    flows: Iterable[np.ndarray] | None = None,  # yields [H, W, 2] flow t-1 -> t pixels per frame (refiner memory)
    options: InferenceOptions = InferenceOptions(),
) -> Iterator[FramePrediction]:
    """Causal prediction: frame t's output is yielded before frame t+1 is read. With ``refiner``,
    frame t's upsampled logits are refined with frame t's RGB, residual and (memory input) the
    refiner's own probability of frame t-1 moved by frame t's flow, before the sigmoid (and the
    mask limited to ``options.refiner_reach`` around the GMM's own)."""
    return decode_logits(stream_logits(model, features, cues, options.queue_padding), frame_hw, dilation_radius,
                         refiner, {"frames": frames, "residuals": residuals, "flows": flows}, options)


def decode_logits(
    patch_logits: Iterable[torch.Tensor],  # yields [H', W'] per frame, in order (a GMM's stream_logits)
    frame_hw: tuple[int, int],
    dilation_radius: int,
    refiner: MaskRefiner | None = None,
    pixel_streams: Mapping[str, Iterable[np.ndarray] | None] | None = None,  # "frames" / "residuals" / "flows", as there
    options: InferenceOptions = InferenceOptions(),
) -> Iterator[FramePrediction]:
    """The part of :func:`predict_sequence` after the GMM: patch logits to probability and mask (upsampling,
    the refiner with its ``pixel_streams``, its support, the decision), causally; any stream of patch logits
    may feed it (a benchmark's average of several GMMs, say). ``options.queue_padding`` is the GMM's, unused here."""
    streams = {}
    if refiner is not None:
        used = {name: ((pixel_streams or {}).get(name), needed) for name, needed in
                (("frames", refiner.config.use_rgb), ("residuals", refiner.config.use_residual),
                 ("flows", refiner.config.use_previous))}
        missing = [name for name, (stream, needed) in used.items() if needed and stream is None]
        if missing:
            raise ValueError(f"this model's pixel refiner needs the {', '.join(missing)} (RGB frames and flow stage arrays)")
        streams = {name: iter(stream) for name, (stream, needed) in used.items() if needed}
    previous = torch.zeros((1, 1, *frame_hw))  # the refiner's last probability (memory input)
    for index, logits in enumerate(patch_logits):
        upsampled = upsample_logits(logits[None].float(), tuple(frame_hw))  # [1, H, W]
        support = None  # [H, W] bool: where the refined mask may be
        if refiner is not None and options.refiner_reach is not None:
            gmm_prob = torch.sigmoid(upsampled)[0].numpy()
            threshold = moving_threshold(gmm_prob)
            support = (np.zeros(gmm_prob.shape, bool) if threshold is None
                       else dilate(gmm_prob > threshold, options.refiner_reach))
        if refiner is not None:
            try:
                current = {name: np.asarray(next(stream))[None] for name, stream in streams.items()}
            except StopIteration:
                raise InputDataError(f"the frames or the flow stage's arrays end before frame {index}; the refiner "
                                     "needs them for every frame (rerun ingest and flow)", frame=index) from None
            inputs = pixel_inputs(refiner.config, current.get("frames"), current.get("residuals"), current.get("flows"))
            with torch.no_grad():
                memory = (memory_input(previous, inputs.flow, torch.tensor([index == 0]))
                          if refiner.config.use_previous else None)
                upsampled = refiner(upsampled[:, None], inputs.residual, inputs.rgb, memory)[:, 0]
        probability = torch.sigmoid(upsampled)  # [1, H, W]
        previous = probability[:, None]
        prob = probability[0].numpy()
        yield FramePrediction(prob, decide_mask(prob, dilation_radius, support, options.refiner_regions), support)


def load_for_features(checkpoint: dict, source: str, feature_attrs: Mapping, feature_dim: int) -> tuple[GMM, MaskRefiner | None]:
    """The GMM and pixel refiner (None if it has none) of ``checkpoint``, after checking that it fits
    features with these artifact attributes (backbone, patch size) and channel count (the motion cue
    being available)."""
    check_compatible(checkpoint, source, feature_attrs.get("backbone"), feature_dim, feature_attrs.get("patch_size"),
                     cue_available=True)
    return load_gmm(checkpoint, source), load_refiner(checkpoint, source)


def predict_stored_sequence(
    model: GMM,
    refiner: MaskRefiner | None,
    frames,  # [N, H, W, 3] uint8 (frames.zarr), lazy
    features,  # [N, H', W', C] float16 (03_features), lazy
    flow: Mapping,  # the 03_flow group: "cue" [N, H', W', 2], "residual" and "flow" [N, H, W, 2], lazy
    dilation_radius: int,
    features_source: str = "features",
    frames_source: str = "frames",
    options: InferenceOptions = InferenceOptions(),
) -> Iterator[FramePrediction]:
    """:func:`predict_sequence` over a sequence's stored artifacts, reading one frame of each at a
    time (the frames, residual and flow only with a refiner that uses them), at the frames' size.

    The shapes are checked when called, before the first frame is read: a mismatch raises
    InputDataError naming ``features_source`` and ``frames_source`` (the artifacts' paths).
    """
    cues, residuals, flows = flow["cue"], flow["residual"], flow["flow"]
    count, height, width = frames.shape[:3]
    if (features.shape[0] != count or cues.shape[:3] != features.shape[:3]
            or (refiner is not None and (residuals.shape[:3] != frames.shape[:3] or flows.shape[:3] != frames.shape[:3]))):
        raise InputDataError(
            f"{features_source} {features.shape} / flow cue {cues.shape} / flow residual {residuals.shape} "
            f"/ flow {flows.shape} do not match {frames_source} {frames.shape}; re-run the features and flow stages"
        )

    def frame_by_frame(array, dtype=None):  # a function, so each generator binds its own array
        return (np.asarray(array[i], dtype) for i in range(count))

    cue_stream = frame_by_frame(cues, np.float32) if model.config.cue_channels else None
    pixel_streams = {}
    if refiner is not None:
        pixel_streams = {"frames": frame_by_frame(frames), "residuals": frame_by_frame(residuals),
                         "flows": frame_by_frame(flows)}
    return predict_sequence(model, frame_by_frame(features, np.float32), cue_stream, (height, width), dilation_radius,
                            refiner, **pixel_streams, options=options)


def predict_training_sequence(
    model: GMM, sequence: TrainingSequence, dilation_radius: int, refiner: MaskRefiner | None = None,
    options: InferenceOptions = InferenceOptions(),
) -> Iterator[FramePrediction]:
    """:func:`predict_sequence` over a :class:`TrainingSequence` (its cue only if the model uses one,
    its frames, residual and flow only with a refiner), at the size of its ground-truth masks."""
    cues = sequence.per_frame("cue") if model.config.cue_channels else None
    return predict_sequence(model, sequence.per_frame("features"), cues, tuple(sequence.masks.shape[1:]),
                            dilation_radius, refiner, sequence.per_frame("frames"), sequence.per_frame("residual"),
                            sequence.per_frame("flow"), options)


def evaluate_gmm(
    model: GMM, sequences: Iterable[TrainingSequence], dilation_radius: int, refiner: MaskRefiner | None = None
) -> dict[str, float]:
    """Validation scores of the causal masks, each the mean over sequences of a per-frame mean: ``J``
    (IoU, both empty = 1), ``F`` (DAVIS boundary F-measure) and ``JF``, their mean (DAVIS's ranking)."""
    per_sequence = []  # [J, F] of each sequence
    for sequence in sequences:
        scores = []
        for i, prediction in enumerate(predict_training_sequence(model, sequence, dilation_radius, refiner)):
            truth = np.asarray(sequence.masks[i], bool)
            scores.append((jaccard(prediction.mask, truth), boundary_f_measure(prediction.mask, truth)))
        per_sequence.append(np.mean(scores, axis=0))
    j, f = np.mean(per_sequence, axis=0) if per_sequence else (0.0, 0.0)
    return {"J": float(j), "F": float(f), "JF": float((j + f) / 2)}
