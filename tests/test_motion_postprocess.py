"""Otsu, the nothing-moving rule, the decoding with dilation and the classical probability (ggd_flow.motion.postprocess)."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.filters import threshold_otsu

from ggd_flow.metrics.masks import dilate
from ggd_flow.motion.flow import cue_scale
from ggd_flow.motion.postprocess import (
    BinarizeConfig,
    binarize,
    classical_motion_prob,
    describe_rule,
    otsu_split,
    otsu_threshold,
    regions_touching,
)


def object_map(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A clear object (prob ~0.9) on a low-noise background (~0.05). Returns (prob, object mask)."""
    rng = np.random.default_rng(seed)
    prob = np.clip(0.05 + 0.03 * rng.standard_normal((60, 80)), 0, 1)
    mask = np.zeros((60, 80), bool)
    mask[20:35, 30:50] = True
    prob[mask] = np.clip(0.9 + 0.03 * rng.standard_normal(mask.sum()), 0, 1)
    return prob.astype(np.float32), mask


@pytest.mark.parametrize("seed", range(6))
def test_otsu_matches_skimage(seed):
    rng = np.random.default_rng(seed)
    prob = rng.beta(0.5 + seed, 2.0, size=(48, 64))
    prob[5:20, 10:30] += rng.random()
    prob = prob.astype(np.float32 if seed % 2 else np.float64)
    assert otsu_threshold(prob) == pytest.approx(threshold_otsu(prob), rel=1e-6, abs=1e-9)


def test_otsu_on_constant_and_bimodal_maps():
    assert otsu_split(np.full((5, 5), 0.3)) == (pytest.approx(0.3), 0.0)
    prob, mask = object_map()
    threshold, separation = otsu_split(prob)
    assert prob[~mask].max() < threshold < prob[mask].min()
    assert separation == pytest.approx(prob[mask].mean() - prob[~mask].mean(), abs=0.01)
    with pytest.raises(ValueError, match="NaN"):
        otsu_threshold(np.array([[0.0, np.nan]]))
    with pytest.raises(AssertionError, match=r"\[H, W\]"):
        otsu_threshold(np.zeros(5))


def test_rule_description_follows_the_constants():
    assert describe_rule() == ("Otsu per frame on prob (256 bins); empty when max(prob) < 0.5 or the Otsu class "
                               "means differ by < 0.2 (ggd_flow.motion.postprocess.binarize)")
    assert "max(prob) < 0.7" in describe_rule(BinarizeConfig(min_peak=0.7))


@pytest.mark.parametrize(
    "prob",
    [
        np.zeros((40, 50), np.float32),  # all zero
        np.full((40, 50), 0.7, np.float32),  # flat, even if high
        np.ones((40, 50), np.float32),  # everything "moves" equally: indistinguishable from ego-motion
        np.clip(0.2 + 0.1 * np.random.default_rng(1).standard_normal((40, 50)), 0, 1).astype(np.float32),  # noise
        np.clip(0.8 + 0.03 * np.random.default_rng(2).standard_normal((40, 50)), 0, 1).astype(np.float32),  # high noise
    ],
    ids=["zeros", "flat", "ones", "low-noise", "high-flat-noise"],
)
def test_nothing_moving_gives_an_empty_mask(prob):
    mask = binarize(prob, dilation_radius=2)
    assert mask.shape == prob.shape and mask.dtype == bool
    assert not mask.any()


def test_clear_object_is_found_and_dilated():
    prob, mask = object_map()
    np.testing.assert_array_equal(binarize(prob, 0), mask)
    np.testing.assert_array_equal(binarize(prob, 3), dilate(mask, 3))
    assert binarize(prob, 3).sum() > mask.sum()
    # The rules are thresholds that can be moved: a stricter separation empties the mask.
    assert not binarize(prob, 0, BinarizeConfig(min_separation=0.95)).any()
    assert not binarize(prob, 0, BinarizeConfig(min_peak=0.99)).any()
    with pytest.raises(ValueError, match="dilation_radius"):
        binarize(prob, -1)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        binarize(prob * 2, 0)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        binarize(np.full((4, 4), np.nan), 0)


def test_classical_prob_is_linear_in_cue_units_and_clipped():
    shape = (30, 40)
    unit = cue_scale(shape)
    residual = np.zeros(shape + (2,), np.float32)
    residual[0, 0] = (unit * 1.0, 0.0)  # 1 cue unit
    residual[0, 1] = (0.0, unit * 0.5)
    residual[0, 2] = (unit * 30, unit * 40)  # far beyond: clipped
    prob = classical_motion_prob(residual, half_cue=1.0)
    assert prob.shape == shape and prob.dtype == np.float32
    assert prob[0, 0] == pytest.approx(0.5) and prob[0, 1] == pytest.approx(0.25)
    assert prob[0, 2] == 1.0 and prob[5, 5] == 0.0
    assert classical_motion_prob(residual, half_cue=0.5)[0, 1] == pytest.approx(0.5)
    with pytest.raises(AssertionError, match="residual"):
        classical_motion_prob(residual[..., 0])


def test_regions_touching_keeps_whole_8_connected_regions_with_a_seed():
    mask = np.zeros((7, 9), bool)
    mask[0:2, 0:2] = True  # seeded
    mask[2, 2] = True  # joined to it diagonally only
    mask[5:7, 6:9] = True  # no seed
    seeds = np.zeros_like(mask)
    seeds[0, 0] = seeds[4, 4] = True  # one inside a region, one on the background
    kept = regions_touching(mask, seeds)
    expected = np.zeros_like(mask)
    expected[0:2, 0:2] = expected[2, 2] = True
    np.testing.assert_array_equal(kept, expected)
    assert not regions_touching(np.zeros_like(mask), seeds).any()
    with pytest.raises(AssertionError, match="must be one"):
        regions_touching(mask, seeds[:, :3])
