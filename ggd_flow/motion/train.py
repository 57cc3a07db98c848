"""Training of the GMM on in-memory (or lazily read) sequences: clips, augmentation, losses, loop.

No file I/O here: the ``gmm_train`` stage loads the sequences and writes the checkpoint dicts
this module returns. Every random choice of step ``s`` is drawn from generators seeded with
``(seed, s)``, so a run resumed from a checkpoint continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, field, fields
from typing import Callable, Iterator, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from ggd_flow.config import require_numbers
from ggd_flow.errors import CatalogError
from ggd_flow.motion.gmm import GMM, GMMConfig

CHECKPOINT_FORMAT = "ggd-flow-gmm/1"


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings of the ``gmm_train`` stage (catalog block ``gmm:``)."""

    steps: int = 1000
    """Maximum optimiser steps."""
    batch_size: int = 8
    """Clips per step."""
    lr: float = 3e-4
    """AdamW learning rate (cosine decay to 5 % over ``steps``)."""
    weight_decay: float = 0.05
    """AdamW weight decay."""
    lambda_l1: float = 1.0
    """lambda_1: weight of the L1 loss on probabilities."""
    lambda_bce: float = 1.0
    """lambda_2: weight of the binary entropy (BCE) loss on logits."""
    lambda_dice: float = 1.0
    """lambda_3: weight of the soft Dice loss."""
    seed: int = 0
    """Seed of every random choice (clips, augmentation, initialisation, dropout)."""
    eval_every: int = 100
    """Steps between validation passes (early stopping and checkpoints)."""
    patience: int = 4
    """Stop after this many validation passes without a better validation J."""
    max_minutes: float = 0.0
    """Wall-clock cap on training (0 = none); the best model so far is kept."""
    flip_prob: float = 0.5
    """Probability of a horizontal flip of a clip (features, cue with negated x, masks)."""
    feature_noise: float = 0.02
    """Standard deviation of Gaussian noise added to features (ALIKE features are unit vectors)."""
    feature_dropout: float = 0.1
    """Probability of zeroing each feature channel of a clip."""
    cue_noise: float = 0.1
    """Standard deviation of Gaussian noise added to the cue (cue units)."""
    max_stride: int = 2
    """Queue frames are taken every k * queue_stride frames, k drawn in 1..max_stride (speed augmentation)."""
    toy_fraction: float = 0.4
    """Fraction of clips drawn from synthetic toy sequences (when there are any)."""
    target_scale: float = 0.5
    """Losses are computed on masks resized to this fraction of the frame size (speed)."""
    prior_drop: float = 0.2
    """Mask feedback only: probability that a clip's previous-frame probability is all zeros (as at
    a sequence start or after the model lost an object), so the model cannot rely on it alone."""
    prior_noise: float = 0.15
    """Mask feedback only: standard deviation of the noise added to the previous-frame probability."""
    prior_clutter: float = 0.3
    """Mask feedback only: probability, each drawn independently, of shifting the previous-frame
    probability by a patch, of a false rectangle in it and of an erased one (the mistakes the
    model's own output makes)."""
    feedback_steps: int = 5
    """Mask feedback only: consecutive frames each clip is run through, feeding the model's own
    probability forward (the first frame gets the perturbed ground truth of the frame before it);
    the loss is on the last. Trains on the model's own outputs, as inference feeds them."""

    def __post_init__(self) -> None:
        require_numbers(self, "gmm")
        if min(self.steps, self.batch_size, self.eval_every, self.max_stride, self.feedback_steps) < 1:
            raise CatalogError("gmm.steps, gmm.batch_size, gmm.eval_every, gmm.max_stride and gmm.feedback_steps must be >= 1")

    @classmethod
    def from_params(cls, params: dict) -> "TrainConfig":
        """Build from the catalog's ``gmm:`` block; keys that are not training settings are ignored."""
        names = {f.name for f in fields(cls)}
        values = {k: v for k, v in params.items() if k in names}
        try:
            return cls(**values)
        except TypeError as error:
            raise CatalogError(f"gmm parameters: {error}") from error


def model_config_from_params(params: dict, feature_dim: int) -> GMMConfig:
    """GMMConfig from the catalog's ``gmm:`` block: its GMMConfig field names, plus ``use_cue``
    (True: the 2-channel ego-motion residual cue; False: the paper's features-only model)."""
    names = {f.name for f in fields(GMMConfig)} - {"feature_dim", "cue_channels"}
    values = {k: v for k, v in params.items() if k in names}
    try:
        return GMMConfig(feature_dim=feature_dim, cue_channels=2 if params.get("use_cue", True) else 0, **values)
    except (TypeError, ValueError) as error:
        raise CatalogError(f"gmm parameters: {error}") from error


@dataclass
class TrainingSequence:
    """One sequence to train or validate on; arrays may be lazy (zarr) and are read per clip."""

    name: str
    features: object  # [N, H', W', C] float16/float32 (numpy or zarr array)
    masks: object  # [N, H, W] bool ground truth
    cue: object | None = None  # [N, H', W', K] float32, or None for a features-only model
    synthetic: bool = False
    """True for toy sequences (drawn with probability ``toy_fraction``)."""
    frames: object | None = None  # [N, H, W, 3] uint8 RGB; needed only to train the pixel refiner
    residual: object | None = None  # [N, H, W, 2] ego-motion residual in pixels (03_flow); refiner only
    flow: object | None = None  # [N, H, W, 2] flow t-1 -> t in pixels (03_flow); refiner memory only

    def __post_init__(self) -> None:
        n = self.features.shape[0]
        if self.masks.shape[0] != n or (self.cue is not None and self.cue.shape[:3] != self.features.shape[:3]):
            raise ValueError(
                f"sequence '{self.name}': features {tuple(self.features.shape)}, masks {tuple(self.masks.shape)} and "
                f"cue {None if self.cue is None else tuple(self.cue.shape)} disagree on frames or grid"
            )
        for name, array, channels in (("frames", self.frames, 3), ("residual", self.residual, 2), ("flow", self.flow, 2)):
            if array is not None and tuple(array.shape) != (*self.masks.shape, channels):
                raise ValueError(
                    f"sequence '{self.name}': {name} {tuple(array.shape)} do not match masks {tuple(self.masks.shape)}"
                )

    def __len__(self) -> int:
        return int(self.features.shape[0])

    def per_frame(self, name: str) -> Iterator | None:
        """The array field ``name`` frame by frame (read lazily, in order), or None if it is absent."""
        array = getattr(self, name)
        return None if array is None else (array[i] for i in range(len(self)))


# -- losses -------------------------------------------------------------------------------------
def l1_loss(prob: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error of probabilities ``[B, H, W]`` against targets ``[B, H, W]`` in [0, 1]."""
    assert prob.shape == target.shape, (prob.shape, target.shape)
    return (prob - target).abs().mean()


def bce_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean binary entropy of ``sigmoid(logits)`` ``[B, H, W]`` against targets ``[B, H, W]``."""
    assert logits.shape == target.shape, (logits.shape, target.shape)
    return F.binary_cross_entropy_with_logits(logits, target)


def dice_loss(prob: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    """Soft Dice loss ``1 - (2 sum(p t) + s) / (sum p + sum t + s)`` per sample, averaged over the batch.

    ``smooth`` keeps frames with an empty ground truth defined (and rewards an empty prediction).
    """
    assert prob.shape == target.shape and prob.ndim == 3, (prob.shape, target.shape)
    inter = (prob * target).sum(dim=(1, 2))
    total = prob.sum(dim=(1, 2)) + target.sum(dim=(1, 2))
    return (1 - (2 * inter + smooth) / (total + smooth)).mean()


def combined_loss(logits: torch.Tensor, target: torch.Tensor, config: TrainConfig) -> dict[str, torch.Tensor]:
    """``lambda_1 L1 + lambda_2 BCE + lambda_3 Dice`` of ``logits [B, H, W]`` vs ``target [B, H, W]``."""
    prob = torch.sigmoid(logits)
    parts = {"l1": l1_loss(prob, target), "bce": bce_loss(logits, target), "dice": dice_loss(prob, target)}
    parts["total"] = config.lambda_l1 * parts["l1"] + config.lambda_bce * parts["bce"] + config.lambda_dice * parts["dice"]
    return parts


# -- clips --------------------------------------------------------------------------------------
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


def augment_clip(clip: dict, rng: np.random.Generator, config: TrainConfig) -> dict:
    """Flip, feature noise/channel dropout and cue noise, the same for all frames of the clip.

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


def draw_sequence(sequences: Sequence[TrainingSequence], toy_fraction: float, rng: np.random.Generator) -> TrainingSequence:
    """A toy sequence with probability ``toy_fraction`` (when there are both kinds), else a real one;
    within the kind in proportion to length, so every frame is equally likely."""
    toy = [s for s in sequences if s.synthetic]
    real = [s for s in sequences if not s.synthetic]
    pool = toy if toy and (not real or rng.random() < toy_fraction) else real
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
    sequence = draw_sequence(sequences, config.toy_fraction, rng)
    steps = config.feedback_steps if model_config.mask_feedback else 1
    clips, times, strides = [], [], []
    for _ in range(config.batch_size):
        t = int(rng.integers(0, len(sequence)))
        stride = model_config.queue_stride * int(rng.integers(1, config.max_stride + 1))
        clips.append(augment_clip(read_clip(sequence, t, model_config.queue_length, stride, steps), rng, config))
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


def upsample_logits(logits: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear upsampling of patch logits ``[B, H', W']`` to ``[B, *size]`` (the frame size)."""
    return F.interpolate(logits[:, None], size=size, mode="bilinear", align_corners=False)[:, 0]


# -- loop ---------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What :func:`train_gmm` returns; ``checkpoint`` is the dict to save (best model)."""

    checkpoint: dict
    history: list[dict] = field(default_factory=list)


def make_checkpoint(
    model: GMM,
    train_config: TrainConfig,
    meta: dict,
    step: int,
    history: list[dict],
    best: dict,
    optimizer: torch.optim.Optimizer | None = None,
) -> dict:
    """A ``weights_only``-loadable dict: plain containers of tensors, numbers and strings.

    ``best`` holds the best validation metrics and ``state_dict`` of the best model so far;
    ``optimizer``/``last_state_dict`` make it resumable (dropped from the shipped model).
    """
    checkpoint = {
        "format": CHECKPOINT_FORMAT,
        "config": model.config.to_dict(),
        "train_config": asdict(train_config),
        "state_dict": {k: v.detach().clone() for k, v in best["state_dict"].items()},
        "metrics": dict(best["metrics"]),
        "step": int(step),
        "best_step": int(best["step"]),
        "history": [dict(h) for h in history],
        **meta,
    }
    if optimizer is not None:
        checkpoint["last_state_dict"] = {k: v.detach().clone() for k, v in model.state_dict().items()}
        checkpoint["optimizer"] = copy.deepcopy(optimizer.state_dict())  # Adam moments change in place
    return checkpoint


def cosine_decay(step: int, steps: int) -> float:
    """Learning-rate factor at ``step``: cosine from 1 to 5 % over ``steps``, then 5 %."""
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(step, steps) / steps))


def train_gmm(
    model_config: GMMConfig,
    train_config: TrainConfig,
    train_sequences: Sequence[TrainingSequence],
    validate: Callable[[GMM], dict],
    meta: dict,
    resume: dict | None = None,
    on_checkpoint: Callable[[dict], None] | None = None,
    log: Callable[[str], None] = print,
) -> TrainResult:
    """Train with early stopping on ``validate(model)["J"]`` (higher is better).

    ``meta`` (backbone, patch size, cue setting, split, ...) is copied into every checkpoint.
    ``resume`` is a checkpoint dict from an earlier ``on_checkpoint`` call of the same settings.
    """
    if not train_sequences:
        raise CatalogError("gmm_train: no training sequences (set gmm.train_sequences in the catalog)")
    torch.manual_seed(train_config.seed)
    model = GMM(model_config)
    optimizer = torch.optim.AdamW(model.parameters(), lr=train_config.lr, weight_decay=train_config.weight_decay)
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: cosine_decay(s, train_config.steps))
    start, history = 0, []
    best = {"J": -1.0, "step": 0, "metrics": {}, "state_dict": model.state_dict()}
    if resume is not None:
        if resume.get("config") != model_config.to_dict() or resume.get("train_config") != asdict(train_config):
            raise CatalogError("gmm_train: the checkpoint to resume was made with other settings; delete it to start over")
        model.load_state_dict(resume["last_state_dict"])
        optimizer.load_state_dict(resume["optimizer"])
        start, history = int(resume["step"]), list(resume["history"])
        schedule.last_epoch = start
        best = {"J": float(resume["metrics"]["J"]), "step": int(resume["best_step"]), "metrics": dict(resume["metrics"]),
                "state_dict": resume["state_dict"]}
    began = time.monotonic()
    stale = sum(1 for h in history if h["step"] > best["step"])  # evaluations without improvement
    step, window_losses = start, []  # losses since the last validation pass
    while step < train_config.steps:
        model.train()
        torch.manual_seed(train_config.seed * 1_000_003 + step)  # dropout of this step
        batch = sample_batch(train_sequences, model_config, train_config, step)
        prior = fed_back_prior(model, batch)
        logits = model(batch["current"], batch["queue"], batch["current_cue"], batch["queue_cue"], prior)
        losses = combined_loss(upsample_logits(logits, tuple(batch["target"].shape[1:])), batch["target"], train_config)
        optimizer.zero_grad()
        losses["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        schedule.step()
        window_losses.append(float(losses["total"].detach()))
        step += 1
        out_of_time = train_config.max_minutes and time.monotonic() - began > 60 * train_config.max_minutes
        if step % train_config.eval_every and step < train_config.steps and not out_of_time:
            continue
        model.eval()
        metrics = {k: float(v) for k, v in validate(model).items()}
        record = {"step": step, "loss": float(np.mean(window_losses)), **{f"val_{k}": v for k, v in metrics.items()}}
        window_losses = []
        history.append(record)
        improved = metrics["J"] > best["J"]
        if improved:
            best = {"J": metrics["J"], "step": step, "metrics": metrics,
                    "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()}}
            stale = 0
        else:
            stale += 1
        log(f"gmm_train step {step}/{train_config.steps} loss {record['loss']:.4f} val J {metrics['J']:.3f}"
            f" (best {best['J']:.3f} at {best['step']})")
        if on_checkpoint is not None:
            on_checkpoint(make_checkpoint(model, train_config, meta, step, history, best, optimizer))
        if stale >= train_config.patience or out_of_time:
            break
    model.load_state_dict(best["state_dict"])
    return TrainResult(make_checkpoint(model, train_config, meta, step, history, best), history)
