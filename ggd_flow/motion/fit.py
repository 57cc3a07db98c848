"""Training the motion model as the ``gmm_train`` stage does: the GMM, then its pixel refiner, with
a crash-safe resume file.

A training run takes minutes to an hour, so it keeps a resumable checkpoint (:class:`ResumeFile`,
next to the model file) after every validation pass of the GMM, and once more, marked
``gmm_finished``, before the refiner trains. A killed run started again with the same settings
continues from it: the GMM from its last validation pass (exactly as an uninterrupted run), or,
when the GMM had finished, the refiner from scratch on the finished GMM. The file is the run's
scratch state, not an artifact: the engine commits only the final model, and the caller discards
the file once that is saved.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Sequence

import torch

from ggd_flow.motion.gmm import GMMConfig
from ggd_flow.motion.infer import evaluate_gmm, load_gmm
from ggd_flow.motion.refine_train import train_refiner
from ggd_flow.motion.train import resume_matches, train_gmm
from ggd_flow.motion.training_config import GMMTrainingParams
from ggd_flow.motion.training_data import TRAINING_FLOW_KEYS, TrainingSequence


class ResumeFile:
    """The resumable checkpoint of a training run: ``<model>.resume.pt`` next to the model file."""

    def __init__(self, path: Path):
        self.path = Path(path)

    @classmethod
    def next_to(cls, model_path: Path) -> "ResumeFile":
        return cls(Path(model_path).with_suffix(".resume.pt"))

    def load(self) -> dict | None:
        """The saved checkpoint, or None when there is none."""
        if not self.path.exists():
            return None
        return torch.load(self.path, map_location="cpu", weights_only=True)

    def save(self, checkpoint: dict) -> None:
        """Replace the saved checkpoint atomically (a kill mid-write leaves the previous one)."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        temporary = self.path.with_suffix(".tmp")
        torch.save(checkpoint, temporary)
        os.replace(temporary, self.path)

    def discard(self) -> None:
        self.path.unlink(missing_ok=True)


def training_meta(
    params: GMMTrainingParams,
    model_config: GMMConfig,
    backbone: str,
    patch_size: int,
    train_names: Sequence[str],
    val_names: Sequence[str],
    flow_attrs: dict,
) -> dict:
    """What every checkpoint of the run records besides the model: backbone, patch size, cue, split,
    the flow settings its cue and residual came from, and the validation dilation."""
    return {
        "backbone": backbone,
        "patch_size": int(patch_size),
        "cue": {"channels": model_config.cue_channels, "source": "03_flow cue (ego-motion residual, 1 % of diagonal)"},
        "split": {"train": list(train_names), "val": list(val_names)},
        # The flow the cue and residual came from; a model may run on another (docs/gmm.md, "Flow resolution").
        "flow": {key: flow_attrs.get(key) for key in TRAINING_FLOW_KEYS},
        "val_dilation_radius": params.val_dilation_radius,
    }


def fit_motion_model(
    params: GMMTrainingParams,
    train: Sequence[TrainingSequence],
    val: Sequence[TrainingSequence],
    backbone: str,
    patch_size: int,
    flow_attrs: dict,
    resume: ResumeFile | None = None,
    log: Callable[[str], None] = print,
) -> tuple[dict, dict]:
    """Train the GMM on ``train``, early-stopped on ``val``, then (``params.refine``) its pixel refiner.

    ``flow_attrs`` are the flow artifact's attributes (recorded, see :func:`training_meta`). With
    ``resume``, a saved checkpoint of the same settings is continued and every validation pass is
    saved to it. Returns the checkpoint to save as the model and a summary for the manifest.
    """
    model_config = params.model_config(int(train[0].features.shape[-1]))
    meta = training_meta(params, model_config, backbone, patch_size, [s.name for s in train], [s.name for s in val],
                         flow_attrs)
    saved = resume.load() if resume is not None else None
    if saved is not None:
        if resume_matches(saved, meta, model_config, params.training):
            log(f"gmm_train: resuming from {resume.path} at step {saved['step']}")
        else:
            log(f"gmm_train: ignoring {resume.path} (made with other settings)")
            saved = None
    radius = params.val_dilation_radius
    if saved is not None and saved.get("gmm_finished"):
        log(f"gmm_train: the GMM in {resume.path} is finished; training its refiner")
        checkpoint = {k: v for k, v in saved.items() if k not in ("last_state_dict", "gmm_finished")}
    else:
        checkpoint = train_gmm(
            model_config, params.training, train, lambda model: evaluate_gmm(model, val, radius), meta,
            resume=saved, on_checkpoint=resume.save if resume is not None else None, log=log,
        ).checkpoint
    summary = {"steps": checkpoint["step"], "best_step": checkpoint["best_step"], "val_J": round(checkpoint["metrics"]["J"], 4)}
    if params.refine:
        if resume is not None:  # the refiner phase (a few minutes) restarts from the finished GMM if killed
            resume.save({**checkpoint, "last_state_dict": checkpoint["state_dict"], "gmm_finished": True})
        gmm = load_gmm(checkpoint, "the GMM just trained")
        checkpoint = {**checkpoint, "refiner": train_refiner(
            gmm, params.refiner, params.refiner_training, params.training, train,
            lambda refiner: evaluate_gmm(gmm, val, radius, refiner), log=log,
        )}
        summary["refined_val_J"] = round(checkpoint["refiner"]["metrics"]["J"], 4)
    return checkpoint, summary
