"""benchmarks/cue_separability.py: the ROC AUC and the k-frame residual it ranks pixels with."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from cue_separability import baseline_residual_magnitude, roc_auc  # noqa: E402
from ggd_flow.motion.flow import FlowConfig  # noqa: E402


def pairwise_auc(positive: np.ndarray, score: np.ndarray) -> float:
    """The definition: the share of (positive, negative) pairs the score orders right, ties counting half."""
    pos, neg = score[positive], score[~positive]
    return float(np.mean((pos[:, None] > neg[None]) + 0.5 * (pos[:, None] == neg[None])))


def test_auc_is_the_pairwise_definition_with_ties():
    rng = np.random.default_rng(0)
    positive = rng.random(300) < 0.3
    score = np.round(rng.random(300) + 0.4 * positive, 1)  # rounded: many ties
    assert roc_auc(positive, score) == pytest.approx(pairwise_auc(positive, score))
    assert roc_auc(np.array([True, False]), np.array([2.0, 1.0])) == 1.0
    assert roc_auc(np.array([True, False]), np.array([1.0, 2.0])) == 0.0
    assert np.isnan(roc_auc(np.ones(4, bool), np.arange(4.0)))  # one class only: undefined


def test_auc_refuses_mismatched_inputs():
    with pytest.raises(AssertionError, match="must be one"):
        roc_auc(np.ones(3, bool), np.ones(4))


def test_a_longer_baseline_adds_up_a_slow_movers_motion():
    """A textured square moving 1 px per frame over a still textured background: the residual over 3
    frames is about 3 px on the square, while the background stays near 0 either way."""
    rng = np.random.default_rng(1)
    background = (rng.random((96, 128)) * 255).astype(np.uint8)
    patch = (rng.random((24, 24)) * 255).astype(np.uint8)
    frames = []
    for t in range(5):
        image = background.copy()
        image[36:60, 40 + t:64 + t] = patch
        frames.append(np.repeat(image[..., None], 3, axis=2))
    magnitudes = {k: baseline_residual_magnitude(np.stack(frames), k, FlowConfig()) for k in (1, 3)}
    assert len(magnitudes[1]) == 4 and magnitudes[1][0].shape == (96, 128)
    inside = (slice(42, 54), slice(48, 60))  # the square's middle at frame 4
    one, three = float(np.median(magnitudes[1][3][inside])), float(np.median(magnitudes[3][3][inside]))
    assert 0.5 < one < 1.5 and 2.0 < three < 4.0
    assert float(np.median(magnitudes[3][3][:, 100:])) < 0.3  # the still background
