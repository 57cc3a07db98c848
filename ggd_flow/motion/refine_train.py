"""Training of the pixel refiner on the frozen GMM's causal outputs: full-resolution crops of
random frames (unrolled over consecutive frames for a refiner with the memory input), the GMM's
loss, the shared early-stopping loop. See :mod:`ggd_flow.motion.refine` for the refiner itself.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Callable, Sequence

import numpy as np
import torch

from ggd_flow.motion.clips import draw_sequence
from ggd_flow.motion.gmm import GMM, stream_logits, upsample_logits
from ggd_flow.motion.losses import combined_loss
from ggd_flow.motion.refine import MaskRefiner, RefinerConfig, memory_input, pixel_inputs
from ggd_flow.motion.train import EarlyStopping, cosine_decay, run_early_stopping
from ggd_flow.motion.training_config import RefinerTrainConfig, TrainConfig
from ggd_flow.motion.training_data import TrainingSequence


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
    """Train a refiner on the frozen ``gmm``'s outputs, early-stopped on ``validate(refiner)[config.select_on]``
    (the loop of :func:`ggd_flow.motion.train.run_early_stopping`, as the GMM's).

    Returns the checkpoint entry ``{"config", "train_config", "state_dict" (best), "metrics",
    "step", "best_step", "history"}``; validation J of the GMM alone is the first history entry
    (step 0: the zero-initialised refiner is the identity).
    """
    torch.manual_seed(config.seed)
    refiner = MaskRefiner(refiner_config)
    optimizer = torch.optim.AdamW(refiner.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: cosine_decay(s, config.steps))
    logits = {s.name: sequence_logits(gmm, s) for s in train_sequences}
    state = EarlyStopping(metric=config.select_on)
    metrics = state.evaluate(refiner, validate, float("nan"))
    log("refiner step 0 (GMM alone) val " + " ".join(f"{k} {v:.3f}" for k, v in metrics.items()))

    def loss_at(step: int) -> torch.Tensor:  # the crops of step s + 1: the refiner's steps are numbered from 1
        batch = sample_crops(train_sequences, logits, refiner_config, config, step + 1)
        return combined_loss(unrolled_logits(refiner, batch), batch["target"], loss_config)["total"]

    run_early_stopping("refiner", refiner, optimizer, schedule, loss_at, validate, state, steps=config.steps,
                       eval_every=config.eval_every, patience=config.patience, grad_clip=config.grad_clip, log=log)
    return {"config": refiner_config.to_dict(), "train_config": asdict(config), "state_dict": state.best["state_dict"],
            "metrics": state.best["metrics"], "step": int(state.history[-1]["step"]), "best_step": int(state.best["step"]),
            "history": state.history}
