"""Pixel refiner: identity at start, input checks, gradcheck, crops, training, causal inference, loading."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from ggd_flow.errors import CatalogError
from ggd_flow.motion.flow import cue_scale
from ggd_flow.motion.gmm import GMM, GMMConfig
from ggd_flow.motion.infer import ModelMismatchError, evaluate_gmm, load_refiner, predict_sequence
from ggd_flow.motion.refine import (
    MaskRefiner,
    RefinerConfig,
    RefinerTrainConfig,
    pixel_inputs,
    sample_crops,
    sequence_logits,
    train_refiner,
)
from ggd_flow.motion.train import TrainConfig, TrainingSequence

TINY_GMM = GMMConfig(feature_dim=4, cue_channels=2, queue_length=2, model_dim=8, heads=2, ffn_hidden=8, dropout=0.0)


def pixel_sequence(name: str, frames: int, seed: int, grid=(4, 6), cell=8) -> TrainingSequence:
    """A bright rectangle at pixel offsets the patch grid cannot follow, moving against a still
    background: its residual is 3 px, the background's 0. Features and cue carry nothing."""
    rng = np.random.default_rng(seed)
    h, w = grid[0] * cell, grid[1] * cell
    rgb = np.full((frames, h, w, 3), 60, np.uint8)
    residual = np.zeros((frames, h, w, 2), np.float16)
    masks = np.zeros((frames, h, w), bool)
    for t in range(frames):
        top, left = rng.integers(0, h - 12), rng.integers(0, w - 14)
        height, width = rng.integers(5, 12), rng.integers(6, 14)
        masks[t, top : top + height, left : left + width] = True
    rgb[masks] = 200
    residual[masks] = 3.0
    features = rng.normal(size=(frames, *grid, 4)).astype(np.float32)
    cue = np.zeros((frames, *grid, 2), np.float32)
    return TrainingSequence(name, features, masks, cue, frames=rgb, residual=residual)


def test_untrained_refiner_is_the_identity():
    refiner = MaskRefiner(RefinerConfig())
    logits = torch.randn(2, 1, 20, 30)
    out = refiner(logits, torch.randn(2, 2, 20, 30), torch.rand(2, 3, 20, 30))
    assert out.shape == (2, 1, 20, 30) and out.dtype == torch.float32
    assert torch.equal(out, logits)


def test_wrong_inputs_are_refused_by_name():
    refiner = MaskRefiner(RefinerConfig())
    logits = torch.zeros(1, 1, 8, 8)
    with pytest.raises(ValueError, match="needs residual"):
        refiner(logits, None, torch.zeros(1, 3, 8, 8))
    with pytest.raises(ValueError, match=r"rgb must be \[1, 3, 8, 8\]"):
        refiner(logits, torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 8, 9))
    no_rgb = MaskRefiner(RefinerConfig(use_rgb=False))
    with pytest.raises(ValueError, match="takes no rgb"):
        no_rgb(logits, torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 8, 8))
    with pytest.raises(AssertionError, match=r"logits must be \[B, 1, H, W\]"):
        refiner(torch.zeros(1, 8, 8), torch.zeros(1, 2, 8, 8), torch.zeros(1, 3, 8, 8))
    with pytest.raises(ValueError, match="dilations"):
        RefinerConfig(dilations=())
    with pytest.raises(ValueError, match="unknown key"):
        RefinerConfig.from_dict({"widht": 8})
    with pytest.raises(CatalogError, match="refiner_training.lr"):
        RefinerTrainConfig(lr="fast")
    with pytest.raises(CatalogError, match=r"unknown key\(s\) \['step'\] in params.gmm.refiner_training"):
        RefinerTrainConfig.from_dict({"step": 3})


def test_gradcheck_through_every_input():
    torch.manual_seed(0)
    refiner = MaskRefiner(RefinerConfig(width=2, dilations=(1, 2))).double()
    torch.nn.init.normal_(refiner.out.weight)  # away from the zero start, so every path carries gradient
    logits = torch.randn(1, 1, 6, 7, dtype=torch.float64, requires_grad=True)
    residual = (torch.randn(1, 2, 6, 7, dtype=torch.float64) + 0.5).requires_grad_()  # away from sign()'s kink
    rgb = torch.rand(1, 3, 6, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(refiner, (logits, residual, rgb))


def test_pixel_inputs_units_and_layout():
    frames = np.full((2, 10, 12, 3), 255, np.uint8)
    residual = np.ones((2, 10, 12, 2), np.float16)
    residual_t, rgb_t = pixel_inputs(RefinerConfig(), frames, residual)
    assert residual_t.shape == (2, 2, 10, 12) and rgb_t.shape == (2, 3, 10, 12)
    assert torch.allclose(residual_t, torch.full_like(residual_t, 1.0 / cue_scale((10, 12))))
    assert torch.equal(rgb_t, torch.ones_like(rgb_t))
    assert pixel_inputs(RefinerConfig(use_rgb=False), None, residual)[1] is None
    with pytest.raises(ValueError, match="RGB frames"):
        pixel_inputs(RefinerConfig(), None, residual)


def test_crops_are_deterministic_and_flips_negate_the_residual_x():
    sequence = pixel_sequence("a", 6, 0)
    logits = {"a": np.random.default_rng(0).normal(size=(6, 4, 6)).astype(np.float32)}
    plain = RefinerTrainConfig(batch_size=3, crop=16, flip_prob=0.0)
    flipped = dataclasses.replace(plain, flip_prob=1.0)
    a = sample_crops([sequence], logits, RefinerConfig(), plain, step=5)
    b = sample_crops([sequence], logits, RefinerConfig(), plain, step=5)
    c = sample_crops([sequence], logits, RefinerConfig(), flipped, step=5)
    assert a["logits"].shape == (3, 1, 16, 16) and a["target"].shape == (3, 16, 16) and a["rgb"].shape == (3, 3, 16, 16)
    for key in ("logits", "residual", "rgb", "target"):
        assert torch.equal(a[key], b[key]), key
    # The flip draw comes after the crop draws of each sample, so the windows are the same.
    assert torch.equal(c["target"], a["target"].flip(-1))
    assert torch.equal(c["residual"][:, 0], -a["residual"][:, 0].flip(-1))
    assert torch.equal(c["residual"][:, 1], a["residual"][:, 1].flip(-1))
    # Logit noise and scaling change only the GMM logits, the same way at the same step.
    noisy = dataclasses.replace(plain, logit_noise=1.0, logit_scale=0.5)
    d, e = (sample_crops([sequence], logits, RefinerConfig(), noisy, step=5) for _ in range(2))
    assert torch.equal(d["logits"], e["logits"]) and not torch.allclose(d["logits"], a["logits"])
    for key in ("residual", "rgb", "target"):
        assert torch.equal(d[key], a[key]), key


def trained_refiner(steps: int = 150):
    torch.manual_seed(0)
    gmm = GMM(TINY_GMM).eval()
    train = [pixel_sequence("a", 24, 0), pixel_sequence("b", 24, 1)]
    val = [pixel_sequence("v", 10, 2)]
    config = RefinerTrainConfig(steps=steps, batch_size=4, crop=24, lr=1e-2, eval_every=50, patience=10)
    entry = train_refiner(gmm, RefinerConfig(width=8, dilations=(1, 2)), config, TrainConfig(), train,
                          lambda refiner: evaluate_gmm(gmm, val, 0, refiner), log=lambda _: None)
    return gmm, val, entry


def test_training_learns_pixel_boundaries_the_patch_grid_cannot_draw():
    gmm, val, entry = trained_refiner()
    assert entry["history"][0]["step"] == 0  # the GMM alone
    alone = entry["history"][0]["val_J"]
    assert alone < 0.5 and entry["metrics"]["J"] > 0.8 and entry["best_step"] > 0
    assert set(entry) == {"config", "train_config", "state_dict", "metrics", "step", "best_step", "history"}
    refiner = load_refiner({"refiner": entry}, "test")
    assert evaluate_gmm(gmm, val, 0, refiner)["J"] == pytest.approx(entry["metrics"]["J"])


def test_sequence_logits_are_the_causal_stream():
    gmm = GMM(TINY_GMM).eval()
    sequence = pixel_sequence("a", 5, 0)
    logits = sequence_logits(gmm, sequence)
    assert logits.shape == (5, 4, 6) and logits.dtype == np.float32
    with torch.no_grad():
        first = gmm(torch.from_numpy(sequence.features[:1]), torch.zeros(1, 2, 4, 6, 4),
                    torch.from_numpy(sequence.cue[:1]), torch.zeros(1, 2, 4, 6, 2))
    assert np.allclose(logits[0], first[0].numpy(), atol=1e-5)


def test_refined_prediction_is_causal_and_needs_its_inputs():
    gmm, val, entry = trained_refiner(steps=50)
    refiner = load_refiner({"refiner": entry}, "test")
    sequence = val[0]

    def predict(frames: np.ndarray, residual: np.ndarray) -> list[np.ndarray]:
        out = predict_sequence(gmm, iter(sequence.features), iter(sequence.cue), sequence.masks.shape[1:], 0,
                               refiner, iter(frames), iter(residual))
        return [p.prob for p in out]

    base = predict(sequence.frames, sequence.residual)
    changed_frames, changed_residual = sequence.frames.copy(), sequence.residual.copy()
    changed_frames[6:], changed_residual[6:] = 255, 9.0
    changed = predict(changed_frames, changed_residual)
    for t in range(6):
        assert np.array_equal(base[t], changed[t]), t
    assert not np.array_equal(base[6], changed[6])
    with pytest.raises(ValueError, match="needs the RGB frames and the flow residual"):
        next(predict_sequence(gmm, iter(sequence.features), iter(sequence.cue), sequence.masks.shape[1:], 0, refiner))


def test_load_refiner_absent_or_broken():
    assert load_refiner({"format": "x"}, "m.pt") is None
    entry = {"config": RefinerConfig(width=4).to_dict(), "state_dict": MaskRefiner(RefinerConfig(width=8)).state_dict()}
    with pytest.raises(ModelMismatchError, match="m.pt: unreadable pixel refiner"):
        load_refiner({"refiner": entry}, "m.pt")
