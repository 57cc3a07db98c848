"""The report's pictures: matplotlib figures come back as PNG files of the expected size."""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.image import imread

from ggd_flow.report import plots
from ggd_flow.report.data import strip_indices

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def decoded(png: bytes) -> np.ndarray:  # -> [H, W, 4] float RGBA
    assert png.startswith(PNG_SIGNATURE)
    return imread(io.BytesIO(png), format="png")


def path(count: int = 30) -> tuple[np.ndarray, np.ndarray]:
    times = np.linspace(0.0, 3.0, count)
    return times, np.column_stack([np.sin(times), 0.5 * times, 0.01 * np.cos(times)])


def test_trajectory_figure_with_and_without_ground_truth():
    times, reference = path()
    estimate = reference + 0.01
    with_truth = decoded(plots.trajectory_figure(times, estimate, reference, "seq"))
    alone = decoded(plots.trajectory_figure(times, estimate))
    assert with_truth.shape == alone.shape and with_truth.shape[1] == 11 * plots.DPI
    assert not np.array_equal(with_truth, alone)  # the ground truth is drawn


def test_top_view_uses_the_two_axes_the_camera_moved_along():
    assert plots.top_view_axes(path()[1]) == (0, 1)
    assert plots.top_view_axes(np.column_stack([np.zeros(5), np.arange(5.0), 2 * np.arange(5.0)])) == (1, 2)


def test_ate_figure():
    times, _ = path()
    assert decoded(plots.ate_figure(times, np.abs(np.sin(times)), 0.7)).shape[:2] == (240, 1100)


def test_mask_overlay_tints_only_masked_pixels():
    frames = np.full((2, 4, 5, 3), 100, np.uint8)  # [K, H, W, 3]
    masks = np.zeros((2, 4, 5), bool)
    masks[1, 2, 3] = True
    tinted = plots.mask_overlay(frames, masks, (200, 0, 0), opacity=0.5)
    assert tinted.dtype == np.uint8 and tinted[1, 2, 3].tolist() == [150, 50, 50]
    assert np.array_equal(tinted[0], frames[0])


def test_image_grid_of_rgb_and_scalar_rows_with_nan():
    frames = np.random.default_rng(0).integers(0, 256, (3, 12, 16, 3), dtype=np.uint8)
    scalar = np.random.default_rng(1).random((3, 12, 16)).astype(np.float32)
    scalar[:, :4] = np.nan  # drawn grey
    png = plots.image_grid([plots.GridRow("input", frames), plots.GridRow("error", scalar, "viridis", 0, 1, "error")],
                           ["frame 0", "frame 5", "frame 9"])
    assert decoded(png).shape[1] == 1100


def test_image_grid_refuses_rows_of_other_lengths():
    frames = np.zeros((2, 4, 4, 3), np.uint8)
    with pytest.raises(AssertionError, match="2 images for 3 columns"):
        plots.image_grid([plots.GridRow("input", frames)], ["a", "b", "c"])


def test_strip_indices_spread_over_the_sequence():
    assert strip_indices(40, 6).tolist() == [0, 8, 16, 23, 31, 39]
    assert strip_indices(3, 6).tolist() == [0, 1, 2]
    assert strip_indices(0, 6).tolist() == [] and strip_indices(5, 0).tolist() == []


def test_colour_range_ignores_outliers_and_widens_constants():
    values = np.concatenate([np.linspace(1.0, 2.0, 990), np.full(10, 1000.0), [np.nan]])
    low, high = plots.colour_range(values, 95.0)
    assert low == pytest.approx(1.01, abs=0.01) and high < 2.0
    assert plots.colour_range(np.full(5, 2.0)) == pytest.approx((1.9, 2.1))
    assert plots.colour_range(np.full(3, np.nan)) == (None, None)
