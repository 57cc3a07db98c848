"""benchmarks/grid_oracle.py: the ceiling a patch grid, or the pixels themselves, leave a decoded and dilated mask."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from ggd_flow.metrics.masks import dilate, jaccard  # noqa: E402
from grid_oracle import oracle_j  # noqa: E402


def square_masks() -> np.ndarray:  # [2, 56, 70] bool: a 20 x 24 mover, off the 14-px grid
    masks = np.zeros((2, 56, 70), bool)
    masks[0, 9:29, 17:41] = True
    masks[1, 11:31, 20:44] = True
    return masks


def test_the_pixels_undilated_are_the_ground_truth_and_dilated_cost_exactly_the_ring():
    masks = square_masks()
    assert oracle_j(masks, 1, 0) == 1.0
    expected = np.mean([jaccard(dilate(m, 2), m) for m in masks])
    assert abs(oracle_j(masks, 1, 2) - expected) < 1e-12 and expected < 0.8  # the 2-px ring of a 20 x 24 box


def test_a_coarser_grid_scores_no_more_than_the_pixels():
    masks = square_masks()
    assert oracle_j(masks, 14, 0) < oracle_j(masks, 7, 0) < 1.0
