"""The settings of motion-model training: the catalog's ``gmm:`` block and its sections.

The block is flat for the GMM's own settings (architecture fields of :class:`GMMConfig` and
optimisation fields of :class:`TrainConfig` side by side) plus the split, ``use_cue``,
``val_dilation_radius``, ``refine`` and the sub-blocks ``refiner:`` (:class:`RefinerConfig`) and
``refiner_training:`` (:class:`RefinerTrainConfig`). :meth:`GMMTrainingParams.from_params` sorts
the keys into those sections; a key that belongs to none is an error naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

from ggd_flow.config import config_from_dict, require_numbers
from ggd_flow.errors import CatalogError
from ggd_flow.motion.gmm import GMMConfig
from ggd_flow.motion.masks import check_dilation_radius
from ggd_flow.motion.refine import RefinerConfig
from ggd_flow.motion.training_data import training_datasets

MODEL_KEYS = frozenset(f.name for f in fields(GMMConfig)) - {"feature_dim", "cue_channels"}
"""Keys of the ``gmm:`` block that set the architecture (the feature and cue channels come from the data)."""
REFINER_SELECTION = ("J", "JF")
"""Validation scores a refiner can be selected on (``ggd_flow.motion.infer.evaluate_gmm`` returns both)."""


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
    max_steps: int = 0
    """Stop after this many steps (0 = none), the learning-rate schedule still spanning ``steps``: a
    budget that, unlike ``max_minutes``, does not depend on the machine's speed or load (the
    cross-validation compares variants at the steps a baseline reached)."""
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
    cue_gain_min: float = 1.0
    """With ``cue_gain_max``: each clip's cue is multiplied by a factor drawn log-uniformly in
    [cue_gain_min, cue_gain_max] before the cue noise (speed augmentation of the motion itself: a
    slower mover over a slower camera, as camel's); equal bounds multiply by that value without a
    random draw, so the default (1 and 1) leaves the stream of a run without it unchanged."""
    cue_gain_max: float = 1.0
    """Upper bound of the cue gain (see ``cue_gain_min``)."""
    crop_prob: float = 0.0
    """Probability that a batch's clips are cropped to a sub-window of the patch grid (zoom
    augmentation: movers fill more of the frame, as a closer or narrower camera would show them;
    ``clips.crop_clip``). 0 draws nothing, so the random stream is that of a run without it."""
    crop_min_fraction: float = 0.6
    """Smallest side of a crop as a fraction of the grid's; the fraction is uniform in [this, 1],
    one per batch (a batch shares a grid), the same for rows and columns."""
    toy_fraction: float = 0.4
    """Fraction of clips drawn from synthetic toy sequences (when there are any)."""
    paste_fraction: float = -1.0
    """Fraction of the real clips drawn from pasted composites (DAVIS entries with ``paste:``) when there are
    both kinds; negative (the default): composites are real sequences like any other, drawn in proportion
    to length, with no extra random draw (so a run without composites is unchanged)."""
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
    grad_clip: float = 1.0
    """Clip the gradient's global norm to this before each step (0: no clipping)."""

    def __post_init__(self) -> None:
        require_numbers(self, "gmm")
        if min(self.steps, self.batch_size, self.eval_every, self.max_stride, self.feedback_steps) < 1:
            raise CatalogError("gmm.steps, gmm.batch_size, gmm.eval_every, gmm.max_stride and gmm.feedback_steps must be >= 1")
        if self.grad_clip < 0:
            raise CatalogError(f"gmm.grad_clip is {self.grad_clip}; use 0 (no clipping) or a positive norm")
        if self.max_steps < 0:
            raise CatalogError(f"gmm.max_steps is {self.max_steps}; use 0 (no cap) or a number of steps")
        if not 0 < self.cue_gain_min <= self.cue_gain_max:
            raise CatalogError(f"gmm.cue_gain_min is {self.cue_gain_min} and gmm.cue_gain_max {self.cue_gain_max}; "
                               "use 0 < min <= max (1 and 1: no gain)")
        if self.paste_fraction > 1:
            raise CatalogError(f"gmm.paste_fraction is {self.paste_fraction}; use a fraction in [0, 1], or -1 (by length)")
        if not 0 <= self.crop_prob <= 1 or not 0 < self.crop_min_fraction <= 1:
            raise CatalogError(f"gmm.crop_prob is {self.crop_prob} and gmm.crop_min_fraction {self.crop_min_fraction}; "
                               "use a probability in [0, 1] and a fraction in (0, 1]")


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
    """Stop after this many validation passes without a better ``select_on`` score."""
    select_on: str = "JF"
    """Validation score the refiner is early-stopped and selected on: ``JF`` (the mean of J and the
    boundary F-measure, DAVIS's ranking; the refiner's job is outlines) or ``J`` (region IoU, the GMM's;
    it kept an earlier refiner with 0.04 lower F at equal J, docs/gmm.md)."""
    flip_prob: float = 0.5
    """Probability of a horizontal flip of a crop (the residual's x component negated)."""
    logit_noise: float = 0.0
    """Standard deviation of Gaussian noise added to the GMM's patch logits of a crop: on its own
    training sequences the GMM is more confident and more often right than on unseen ones."""
    logit_scale: float = 0.0
    """The patch logits of a crop are multiplied by ``exp(u)``, ``u`` uniform in +-logit_scale."""
    toy_fraction: float = 0.4
    """Fraction of crops from synthetic toy sequences (when there are any)."""
    unroll: int = 4
    """Consecutive frames per crop for a refiner with the memory input (``use_previous``): it runs
    the first ``unroll - 1`` without gradient, each on its own warped output of the frame before
    (the first on the frozen GMM's probability), and the loss is on the last."""
    seed: int = 0
    """Seed of initialisation and of every crop drawn."""
    grad_clip: float = 0.0
    """Clip the gradient's global norm to this before each step (0: no clipping). Off: the shipped
    refiner and every refiner measured in docs/gmm.md trained without clipping (the GMM clips at 1)."""

    def __post_init__(self) -> None:
        require_numbers(self, "gmm.refiner_training", skip=("select_on",))
        if min(self.steps, self.batch_size, self.crop, self.eval_every, self.unroll) < 1:
            raise CatalogError("gmm.refiner_training: steps, batch_size, crop, eval_every and unroll must be >= 1")
        if self.grad_clip < 0:
            raise CatalogError(f"gmm.refiner_training.grad_clip is {self.grad_clip}; use 0 (no clipping) or a positive norm")
        if self.select_on not in REFINER_SELECTION:
            raise CatalogError(f"gmm.refiner_training.select_on is {self.select_on!r}; use one of {list(REFINER_SELECTION)}")

    @classmethod
    def from_dict(cls, values: dict) -> "RefinerTrainConfig":
        return config_from_dict(cls, values, "params.gmm.refiner_training")


TRAIN_KEYS = frozenset(f.name for f in fields(TrainConfig))
"""Keys of the ``gmm:`` block that set the GMM's optimisation."""


@dataclass(frozen=True)
class GMMTrainingParams:
    """The catalog's ``gmm:`` block, sorted into its sections (built by :meth:`from_params`)."""

    train_sequences: tuple[str, ...]
    """Sequences trained on (toy ones count as synthetic)."""
    val_sequences: tuple[str, ...]
    """Sequences early stopping is scored on; never trained on."""
    model: dict[str, Any] = field(default_factory=dict)
    """The :class:`GMMConfig` fields the block sets (the rest keep GMMConfig's defaults)."""
    training: TrainConfig = field(default_factory=TrainConfig)
    """Optimisation of the GMM."""
    use_cue: bool = True
    """True: the 2-channel ego-motion residual cue is a model input; False: the paper's features-only model."""
    val_dilation_radius: int = 1
    """Dilation radius of the masks scored for early stopping (the catalog links it to ``masks.dilation_radius``)."""
    refine: bool = False
    """Train the pixel refiner after the GMM (the catalog turns it on)."""
    refiner: RefinerConfig = field(default_factory=RefinerConfig)
    """Architecture of the pixel refiner (``gmm.refiner:``)."""
    refiner_training: RefinerTrainConfig = field(default_factory=RefinerTrainConfig)
    """Optimisation of the pixel refiner (``gmm.refiner_training:``)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "train_sequences", tuple(self.train_sequences))
        object.__setattr__(self, "val_sequences", tuple(self.val_sequences))
        for name in ("use_cue", "refine"):
            if not isinstance(getattr(self, name), bool):
                raise CatalogError(f"gmm.{name} is {getattr(self, name)!r}; it must be true or false")
        check_dilation_radius(self.val_dilation_radius, "gmm.val_dilation_radius")

    @classmethod
    def from_params(cls, params: dict) -> "GMMTrainingParams":
        """Build from the catalog's ``gmm:`` block; a key of no section raises CatalogError naming it."""
        rest = dict(params)
        for internal in ("model", "training"):  # section names of this class, not keys of the block
            if internal in rest:
                raise CatalogError(f"unknown key(s) ['{internal}'] in params.gmm")
        model = {key: rest.pop(key) for key in sorted(MODEL_KEYS & set(rest))}
        training = config_from_dict(TrainConfig, {key: rest.pop(key) for key in sorted(TRAIN_KEYS & set(rest))}, "params.gmm")
        if "refiner" in rest:
            rest["refiner"] = config_from_dict(RefinerConfig, dict(rest["refiner"] or {}), "params.gmm.refiner")
        if "refiner_training" in rest:
            rest["refiner_training"] = RefinerTrainConfig.from_dict(dict(rest["refiner_training"] or {}))
        try:
            return config_from_dict(cls, {**rest, "model": model, "training": training},
                                    "params.gmm (besides the GMMConfig and TrainConfig fields)")
        except TypeError as error:  # a required key (the split) is missing
            raise CatalogError(f"gmm parameters: {error}") from error

    def model_config(self, feature_dim: int) -> GMMConfig:
        """The GMM's architecture for features of ``feature_dim`` channels."""
        try:
            return GMMConfig(feature_dim=feature_dim, cue_channels=2 if self.use_cue else 0, **self.model)
        except (TypeError, ValueError) as error:
            raise CatalogError(f"gmm parameters: {error}") from error

    @property
    def datasets(self) -> tuple[str, ...]:
        """The catalog datasets training reads for each sequence of the split."""
        return training_datasets(self.refine)

    @property
    def uses_dense_flow(self) -> bool:
        """Whether training reads the dense flow (only a refiner with the memory input needs it)."""
        return self.refine and self.refiner.use_previous

