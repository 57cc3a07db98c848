"""The training loop of the motion models and the GMM's checkpoint format.

:func:`run_early_stopping` is the one optimisation loop: the GMM (:func:`train_gmm`) and the pixel
refiner (``ggd_flow.motion.refine_train.train_refiner``) both run it. :func:`make_checkpoint` is
the dict a training run produces (``torch.load(..., weights_only=True)``-loadable), also the
resumable state (:func:`resume_matches` says whether a saved one fits the current settings).

No file I/O here: ``ggd_flow.motion.fit`` keeps the resume file and the ``gmm_train`` stage writes
the result. Every random choice of step ``s`` is drawn from generators seeded with ``(seed, s)``,
so a run resumed from a checkpoint continues exactly as an uninterrupted one.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import asdict, dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn as nn

from ggd_flow.errors import CatalogError
from ggd_flow.motion.clips import fed_back_prior, sample_batch
from ggd_flow.motion.gmm import GMM, GMMConfig, upsample_logits
from ggd_flow.motion.losses import combined_loss
from ggd_flow.motion.training_config import TrainConfig
from ggd_flow.motion.training_data import TrainingSequence

CHECKPOINT_FORMAT = "ggd-flow-gmm/1"


# -- the loop -----------------------------------------------------------------------------------
@dataclass
class EarlyStopping:
    """Where an early-stopped run stands: steps done, validation history, best model so far."""

    step: int = 0
    """Optimiser steps done."""
    history: list[dict] = field(default_factory=list)
    """One record per validation pass: ``step``, ``loss`` (mean since the pass before), ``val_<metric>``."""
    best: dict = field(default_factory=lambda: {"score": -1.0, "step": 0, "metrics": {}, "state_dict": {}})
    """Best validation ``score`` (of ``metric``), its ``step``, ``metrics`` and the model's ``state_dict`` then."""
    stale: int = 0
    """Validation passes since the best one."""
    metric: str = "J"
    """The validation metric the best model is kept on (a key of what ``validate`` returns; higher is better)."""

    def evaluate(self, model: nn.Module, validate: Callable[[nn.Module], dict], loss: float) -> dict[str, float]:
        """Validate ``model`` (in eval mode) at the current step, record it, keep it if its ``metric`` is the best."""
        model.eval()
        metrics = {k: float(v) for k, v in validate(model).items()}
        if self.metric not in metrics:
            raise KeyError(f"early stopping on '{self.metric}', but validation returned only {sorted(metrics)}")
        self.history.append({"step": self.step, "loss": loss, **{f"val_{k}": v for k, v in metrics.items()}})
        if metrics[self.metric] > self.best["score"]:
            self.best = {"score": metrics[self.metric], "step": self.step, "metrics": metrics,
                         "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()}}
            self.stale = 0
        else:
            self.stale += 1
        return metrics


def cosine_decay(step: int, steps: int) -> float:
    """Learning-rate factor at ``step``: cosine from 1 to 5 % over ``steps``, then 5 %."""
    return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(step, steps) / steps))


def run_early_stopping(
    name: str,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    schedule: torch.optim.lr_scheduler.LRScheduler,
    loss_at: Callable[[int], torch.Tensor],
    validate: Callable[[nn.Module], dict],
    state: EarlyStopping,
    *,
    steps: int,
    eval_every: int,
    patience: int,
    max_minutes: float = 0.0,
    max_steps: int = 0,
    grad_clip: float = 0.0,
    after_evaluation: Callable[[EarlyStopping], None] | None = None,
    log: Callable[[str], None] = print,
) -> EarlyStopping:
    """Optimise from ``state.step`` to ``steps``, validating every ``eval_every`` steps (and at the
    last step or a cap); stop after ``patience`` passes without a better ``validate(model)[state.metric]``,
    after ``max_minutes`` or after ``max_steps`` steps (0: no cap; the schedule still spans ``steps``).

    ``loss_at(s)`` is the loss of step ``s`` (0-based: steps done before it), computed with the
    model in train mode. ``grad_clip`` > 0 clips the gradient's global norm before each step.
    ``after_evaluation(state)`` runs after every validation pass (the GMM saves its checkpoint there).
    """
    began = time.monotonic()
    window_losses: list[float] = []  # losses since the last validation pass
    while state.step < steps:
        model.train()
        loss = loss_at(state.step)
        optimizer.zero_grad()
        loss.backward()
        if grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
        optimizer.step()
        schedule.step()
        window_losses.append(float(loss.detach()))
        state.step += 1
        out_of_budget = ((max_minutes and time.monotonic() - began > 60 * max_minutes)
                         or (max_steps and state.step >= max_steps))
        if state.step % eval_every and state.step < steps and not out_of_budget:
            continue
        metrics = state.evaluate(model, validate, float(np.mean(window_losses)))
        window_losses = []
        shown = " ".join(f"{k} {v:.3f}" for k, v in metrics.items())
        log(f"{name} step {state.step}/{steps} loss {state.history[-1]['loss']:.4f} val {shown}"
            f" (best {state.metric} {state.best['score']:.3f} at {state.best['step']}, {time.monotonic() - began:.0f} s)")
        if after_evaluation is not None:
            after_evaluation(state)
        if state.stale >= patience or out_of_budget:
            break
    return state


# -- the GMM's checkpoint -----------------------------------------------------------------------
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


def resume_matches(checkpoint: dict, meta: dict, model_config: GMMConfig, train_config: TrainConfig) -> bool:
    """Whether a resumable ``checkpoint`` was made with these settings (``meta``: backbone, split, flow, ...)."""
    return (all(checkpoint.get(k) == v for k, v in meta.items()) and checkpoint.get("config") == model_config.to_dict()
            and checkpoint.get("train_config") == asdict(train_config))


# -- the GMM ------------------------------------------------------------------------------------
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
    state = EarlyStopping(best={"score": -1.0, "step": 0, "metrics": {}, "state_dict": model.state_dict()})
    if resume is not None:
        if resume.get("config") != model_config.to_dict() or resume.get("train_config") != asdict(train_config):
            raise CatalogError("gmm_train: the checkpoint to resume was made with other settings; delete it to start over")
        model.load_state_dict(resume["last_state_dict"])
        optimizer.load_state_dict(resume["optimizer"])
        state.step, state.history = int(resume["step"]), list(resume["history"])
        schedule.last_epoch = state.step
        state.best = {"score": float(resume["metrics"][state.metric]), "step": int(resume["best_step"]),
                      "metrics": dict(resume["metrics"]), "state_dict": resume["state_dict"]}
        state.stale = sum(1 for h in state.history if h["step"] > state.best["step"])  # passes without improvement

    def loss_at(step: int) -> torch.Tensor:
        torch.manual_seed(train_config.seed * 1_000_003 + step)  # dropout of this step
        batch = sample_batch(train_sequences, model_config, train_config, step)
        prior = fed_back_prior(model, batch)
        logits = model(batch["current"], batch["queue"], batch["current_cue"], batch["queue_cue"], prior)
        return combined_loss(upsample_logits(logits, tuple(batch["target"].shape[1:])), batch["target"], train_config)["total"]

    def save(progress: EarlyStopping) -> None:
        on_checkpoint(make_checkpoint(model, train_config, meta, progress.step, progress.history, progress.best, optimizer))

    run_early_stopping(
        "gmm_train", model, optimizer, schedule, loss_at, validate, state,
        steps=train_config.steps, eval_every=train_config.eval_every, patience=train_config.patience,
        max_minutes=train_config.max_minutes, max_steps=train_config.max_steps, grad_clip=train_config.grad_clip,
        after_evaluation=save if on_checkpoint is not None else None, log=log,
    )
    model.load_state_dict(state.best["state_dict"])
    return TrainResult(make_checkpoint(model, train_config, meta, state.step, state.history, state.best), state.history)
