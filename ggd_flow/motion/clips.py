"""What one GMM training step sees: clips of a frame and its queue, augmented, stacked into a batch.

Every random choice of step ``s`` is drawn from ``numpy.random.default_rng([seed, s])``, so a batch
depends on the step only (a resumed run continues exactly as an uninterrupted one).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ggd_flow.motion.gmm import GMM, GMMConfig
from ggd_flow.motion.training_config import TrainConfig
from ggd_flow.motion.training_data import TrainingSequence


def queue_indices(t: int, queue_length: int, stride: int = 1) -> list[int]:
    """Frame indices of the queue of frame ``t``, oldest first, the last being t-1; negative = before
    the start (zero padding)."""
    return [t - 1 - stride * (queue_length - 1 - i) for i in range(queue_length)]


def clip_frames(t: int, queue_length: int, stride: int, steps: int = 1) -> list[int]:
    """Frame indices a clip needs, ascending: frames ``t-steps+1 .. t`` and their queues (negative =
    before the start). With ``steps = 1``: the queue of t, then t."""
    needed = {t - j for j in range(steps)}
    for j in range(steps):
        needed.update(queue_indices(t - j, queue_length, stride))
    return sorted(needed)


def read_clip(sequence: TrainingSequence, t: int, queue_length: int, stride: int, steps: int = 1) -> dict[str, np.ndarray]:
    """The frames of :func:`clip_frames` (``frames``): features ``[n, H', W', C]`` float32 (zeros
    before the start), cue ``[n, H', W', K]`` (or None), ``mask [H, W]`` of frame t and
    ``previous_mask [H, W]`` of frame ``t - steps`` (all False before the start)."""
    frames = clip_frames(t, queue_length, stride, steps)
    real = [i for i in frames if i >= 0]

    def gather(array) -> np.ndarray:
        out = np.zeros((len(frames),) + tuple(array.shape[1:]), np.float32)
        out[len(frames) - len(real) :] = np.asarray(array[real], np.float32)
        return out

    before = t - steps
    return {
        "frames": np.asarray(frames),
        "features": gather(sequence.features),
        "cue": None if sequence.cue is None else gather(sequence.cue),
        "mask": np.asarray(sequence.masks[t], bool),
        "previous_mask": np.asarray(sequence.masks[before], bool) if before >= 0 else np.zeros(sequence.masks.shape[1:], bool),
    }


MIN_CROP_PATCHES = 4
"""A crop keeps at least this many patches per side (room for the 3x3 depthwise convolution over the grid)."""


def crop_clip(clip: dict, fraction: float, rng: np.random.Generator) -> dict:
    """The clip cut to a window of ``fraction`` of its patch grid per side (at least
    :data:`MIN_CROP_PATCHES`) at a random position, every frame alike, and the masks to the pixels
    under it. The cue is in units of 1 % of the image diagonal, so it is divided by the window's
    share of the diagonal: the crop is a video of its own with a smaller image, where the same pixel
    motion is a larger cue. Window sizes depend on ``fraction`` and the grid only, so the clips of a
    batch (one sequence, one fraction) stay stackable."""
    features, mask = clip["features"], clip["mask"]  # [n, H', W', C], [H, W]
    (grid_h, grid_w), (height, width) = features.shape[1:3], mask.shape
    rows = min(grid_h, max(MIN_CROP_PATCHES, round(fraction * grid_h)))
    cols = min(grid_w, max(MIN_CROP_PATCHES, round(fraction * grid_w)))
    top, left = int(rng.integers(0, grid_h - rows + 1)), int(rng.integers(0, grid_w - cols + 1))
    # the grid spans the frame evenly (logits are upsampled bilinearly over the whole frame)
    pixel_h, pixel_w = round(rows * height / grid_h), round(cols * width / grid_w)
    pixel_top = min(round(top * height / grid_h), height - pixel_h)
    pixel_left = min(round(left * width / grid_w), width - pixel_w)
    pixels = (slice(pixel_top, pixel_top + pixel_h), slice(pixel_left, pixel_left + pixel_w))
    cue = clip["cue"]
    if cue is not None:
        diagonal_share = float(np.hypot(pixel_h, pixel_w) / np.hypot(height, width))
        cue = cue[:, top : top + rows, left : left + cols] / np.float32(diagonal_share)
    return {"frames": clip["frames"], "features": features[:, top : top + rows, left : left + cols],
            "cue": cue, "mask": mask[pixels], "previous_mask": clip["previous_mask"][pixels]}


def augment_clip(clip: dict, rng: np.random.Generator, config: TrainConfig) -> dict:
    """Flip, feature noise/channel dropout, cue gain and cue noise, the same for all frames of the clip.

    Zero-padded queue frames stay zero: the model must still recognise the sequence start.
    """
    features, cue, mask, previous = clip["features"], clip["cue"], clip["mask"], clip["previous_mask"]
    padded = ~features.any(axis=(1, 2, 3))  # [L+1] frames before the sequence start
    if rng.random() < config.flip_prob:
        features, mask, previous = features[:, :, ::-1], mask[:, ::-1], previous[:, ::-1]
        if cue is not None:
            cue = cue[:, :, ::-1] * np.array([-1.0, 1.0], np.float32)  # x component changes sign
    keep = (rng.random(features.shape[-1]) >= config.feature_dropout).astype(np.float32)
    features = features * keep + rng.normal(0, config.feature_noise, features.shape).astype(np.float32)
    features[padded] = 0
    if cue is not None:
        low, high = config.cue_gain_min, config.cue_gain_max
        gain = low if low == high else np.exp(rng.uniform(np.log(low), np.log(high)))  # no draw without a range
        if gain != 1.0:
            cue = cue * np.float32(gain)
        cue = cue + rng.normal(0, config.cue_noise, cue.shape).astype(np.float32)
        cue[padded] = 0
    return {"frames": clip["frames"], "features": np.ascontiguousarray(features),
            "cue": None if cue is None else np.ascontiguousarray(cue),
            "mask": np.ascontiguousarray(mask), "previous_mask": np.ascontiguousarray(previous)}


def perturbed_prior(previous: np.ndarray, rng: np.random.Generator, config: TrainConfig) -> np.ndarray:
    """What the model is fed as frame t-1's probability in training: ``previous [H', W']`` (the
    ground truth of t-1 as an area fraction per patch) degraded like a model's own output: scaled
    down, shifted by a patch, noisy, with a false and an erased rectangle, or dropped entirely."""
    if rng.random() < config.prior_drop:
        return np.zeros_like(previous)
    height, width = previous.shape
    prior = previous * rng.uniform(0.5, 1.0)
    if rng.random() < config.prior_clutter:  # an object that moved on, or a camera jerk: off by one patch
        prior = np.roll(prior, (int(rng.integers(-1, 2)), int(rng.integers(-1, 2))), axis=(0, 1))
    for value in (rng.uniform(0.5, 1.0), 0.0):  # a false detection, then a miss
        if rng.random() < config.prior_clutter:
            rows, cols = int(rng.integers(1, 4)), int(rng.integers(1, 4))
            top, left = int(rng.integers(0, max(1, height - rows + 1))), int(rng.integers(0, max(1, width - cols + 1)))
            prior[top : top + rows, left : left + cols] = value
    prior = prior + rng.normal(0, config.prior_noise, prior.shape)
    return np.clip(prior, 0.0, 1.0).astype(np.float32)


def draw_sequence(sequences: Sequence[TrainingSequence], toy_fraction: float, rng: np.random.Generator,
                  paste_fraction: float = -1.0) -> TrainingSequence:
    """A toy sequence with probability ``toy_fraction`` (when there are both kinds), else a real one;
    among the real ones a pasted composite with probability ``paste_fraction`` when it is >= 0 and there
    are both kinds; within the pool in proportion to length, so every frame is equally likely."""
    toy = [s for s in sequences if s.synthetic]
    real = [s for s in sequences if not s.synthetic]
    pool = toy if toy and (not real or rng.random() < toy_fraction) else real
    pasted = [s for s in pool if s.pasted]
    if paste_fraction >= 0 and pasted and len(pasted) < len(pool):
        pool = pasted if rng.random() < paste_fraction else [s for s in pool if not s.pasted]
    lengths = np.array([len(s) for s in pool], np.float64)
    return pool[int(rng.choice(len(pool), p=lengths / lengths.sum()))]


def sample_batch(
    sequences: Sequence[TrainingSequence], model_config: GMMConfig, config: TrainConfig, step: int
) -> dict:
    """The batch of step ``step``: current ``[B, H', W', C]``, queue ``[B, L, H', W', C]``, cues, and
    target masks ``[B, h, w]`` float at ``target_scale`` of the frame size. Clips of one batch share
    a grid, so each batch is drawn from one sequence.

    With mask feedback also ``prior [B, H', W']`` (perturbed ground truth of the frame before the
    clip's first frame) and ``history``: the ``feedback_steps - 1`` earlier frames in order, each a
    dict of current/queue/cues and ``valid [B]`` (False for frames before the sequence start)."""
    rng = np.random.default_rng([config.seed, step])
    sequence = draw_sequence(sequences, config.toy_fraction, rng, config.paste_fraction)
    steps = config.feedback_steps if model_config.mask_feedback else 1
    # drawn only when cropping is on, so that without it the stream (and a trained model) is unchanged
    crop = config.crop_prob > 0 and rng.random() < config.crop_prob
    fraction = rng.uniform(config.crop_min_fraction, 1.0) if crop else 1.0
    clips, times, strides = [], [], []
    for _ in range(config.batch_size):
        t = int(rng.integers(0, len(sequence)))
        stride = model_config.queue_stride * int(rng.integers(1, config.max_stride + 1))
        clip = read_clip(sequence, t, model_config.queue_length, stride, steps)
        clips.append(augment_clip(crop_clip(clip, fraction, rng) if crop else clip, rng, config))
        times.append(t)
        strides.append(stride)

    positions = [{int(frame): row for row, frame in enumerate(clip["frames"])} for clip in clips]  # frame -> row

    def frame_inputs(back: int) -> dict:
        """Current frame ``t - back`` of every clip with its queue, stacked over the batch."""
        rows = [
            [position[i] for i in queue_indices(t - back, model_config.queue_length, stride)] + [position[t - back]]
            for position, t, stride in zip(positions, times, strides)
        ]
        features = torch.from_numpy(np.stack([c["features"][r] for c, r in zip(clips, rows)]))  # [B, L+1, H', W', C]
        inputs = {"current": features[:, -1], "queue": features[:, :-1], "current_cue": None, "queue_cue": None,
                  "valid": torch.tensor([t - back >= 0 for t in times])}
        if model_config.cue_channels:
            cue = torch.from_numpy(np.stack([c["cue"][r] for c, r in zip(clips, rows)]))
            inputs["current_cue"], inputs["queue_cue"] = cue[:, -1], cue[:, :-1]
        return inputs

    batch = frame_inputs(0)
    masks = torch.from_numpy(np.stack([c["mask"] for c in clips])).float()  # [B, H, W]
    size = (max(1, round(masks.shape[1] * config.target_scale)), max(1, round(masks.shape[2] * config.target_scale)))
    batch["target"] = F.interpolate(masks[:, None], size=size, mode="area")[:, 0]
    batch["prior"], batch["history"] = None, [frame_inputs(back) for back in range(steps - 1, 0, -1)]
    if model_config.mask_feedback:
        previous = torch.from_numpy(np.stack([c["previous_mask"] for c in clips])).float()[:, None]  # [B, 1, H, W]
        on_grid = F.interpolate(previous, size=tuple(batch["current"].shape[1:3]), mode="area")[:, 0].numpy()  # [B, H', W']
        batch["prior"] = torch.from_numpy(np.stack([
            perturbed_prior(p, rng, config) if t - steps >= 0 else np.zeros_like(p)  # at the start: exactly nothing, as in inference
            for p, t in zip(on_grid, times)
        ]))
    return batch


def fed_back_prior(model: GMM, batch: dict) -> torch.Tensor | None:
    """The previous-frame probability for the batch's last frame: the perturbed ground truth run
    forward through the ``history`` frames with the model's own outputs (no gradient, eval mode)."""
    prior = batch["prior"]
    if not batch["history"]:
        return prior
    was_training = model.training
    model.eval()
    with torch.no_grad():
        for inputs in batch["history"]:
            prob = torch.sigmoid(model(inputs["current"], inputs["queue"], inputs["current_cue"], inputs["queue_cue"], prior))
            prior = torch.where(inputs["valid"][:, None, None], prob, prior)  # before the start: still nothing known
    model.train(was_training)
    return prior
