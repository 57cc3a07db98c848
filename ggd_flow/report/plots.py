"""The report's pictures, drawn by matplotlib (object API on the Agg canvas, no pyplot state) and
returned as PNG bytes. Pure functions of arrays; the caller decides where the bytes go.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

AXIS_NAMES = ("x", "y", "z")
ESTIMATE_STYLE = {"color": "tab:blue", "linewidth": 1.4}
REFERENCE_STYLE = {"color": "0.25", "linewidth": 1.2, "linestyle": "--"}
PREDICTED_MASK_RGB = (230, 40, 40)
TRUE_MASK_RGB = (40, 200, 60)
DPI = 100


def figure_png(figure: Figure) -> bytes:
    """The figure encoded as PNG."""
    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


def _elapsed(times: np.ndarray) -> np.ndarray:  # [K] seconds -> [K] seconds since the first
    """Time since the first stamp: TUM stamps are Unix times, unreadable on an axis."""
    return times - times[0] if len(times) else times


def top_view_axes(positions: np.ndarray) -> tuple[int, int]:  # positions: [K, 3]
    """The two world axes along which the camera moved most (index order): the ground plane of a
    camera carried around a room, whichever axis its world calls up."""
    positions = np.asarray(positions, np.float64)
    assert positions.ndim == 2 and positions.shape[1] == 3, f"positions are [K, 3], got {positions.shape}"
    extent = np.ptp(positions, axis=0) if len(positions) else np.zeros(3)
    first, second = sorted(np.argsort(-extent, kind="stable")[:2])
    return int(first), int(second)


def trajectory_figure(
    times: np.ndarray,  # [K] float64 seconds
    estimate: np.ndarray,  # [K, 3] camera centres, aligned onto the reference when there is one
    reference: np.ndarray | None = None,  # [K, 3] ground-truth camera centres matched to estimate
    title: str = "",
) -> bytes:
    """Top view (left) and each axis over time (right), estimate against ground truth."""
    times = np.asarray(times, np.float64)
    estimate = np.asarray(estimate, np.float64)
    assert estimate.shape == (len(times), 3), f"estimate is [K, 3] for {len(times)} times, got {estimate.shape}"
    if reference is not None:
        reference = np.asarray(reference, np.float64)
        assert reference.shape == estimate.shape, f"reference {reference.shape} must match estimate {estimate.shape}"
    figure = Figure(figsize=(11, 4.2), layout="constrained")
    grid = figure.add_gridspec(3, 2, width_ratios=(1, 1.6))
    top = figure.add_subplot(grid[:, 0])
    first, second = top_view_axes(reference if reference is not None else estimate)
    if reference is not None:
        top.plot(reference[:, first], reference[:, second], label="ground truth", **REFERENCE_STYLE)
    top.plot(estimate[:, first], estimate[:, second], label="estimate", **ESTIMATE_STYLE)
    top.plot(*estimate[0, [first, second]], "o", color=ESTIMATE_STYLE["color"], markersize=4, label="start")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel(f"{AXIS_NAMES[first]} [m]")
    top.set_ylabel(f"{AXIS_NAMES[second]} [m]")
    top.set_title(f"top view ({AXIS_NAMES[first]}-{AXIS_NAMES[second]})", fontsize=10)
    top.legend(fontsize=8, loc="best")
    top.grid(alpha=0.3)
    elapsed = _elapsed(times)
    for axis in range(3):
        panel = figure.add_subplot(grid[axis, 1])
        if reference is not None:
            panel.plot(elapsed, reference[:, axis], **REFERENCE_STYLE)
        panel.plot(elapsed, estimate[:, axis], **ESTIMATE_STYLE)
        panel.set_ylabel(f"{AXIS_NAMES[axis]} [m]")
        panel.grid(alpha=0.3)
        if axis < 2:
            panel.tick_params(labelbottom=False)
    panel.set_xlabel("time from the first pose [s]")
    if title:
        figure.suptitle(title, fontsize=11)
    return figure_png(figure)


def ate_figure(
    times: np.ndarray,  # [K] float64 seconds
    errors_cm: np.ndarray,  # [K] float64 position error of each matched pose, cm
    rmse_cm: float,
) -> bytes:
    """Position error along time with its RMSE as a dashed line."""
    times = np.asarray(times, np.float64)
    errors_cm = np.asarray(errors_cm, np.float64)
    assert errors_cm.shape == times.shape, f"errors {errors_cm.shape} must match times {times.shape}"
    figure = Figure(figsize=(11, 2.4), layout="constrained")
    axes = figure.add_subplot()
    axes.plot(_elapsed(times), errors_cm, **ESTIMATE_STYLE)
    axes.axhline(rmse_cm, color="tab:red", linestyle="--", linewidth=1, label=f"RMSE {rmse_cm:.2f} cm")
    axes.set_xlabel("time from the first pose [s]")
    axes.set_ylabel("ATE [cm]")
    axes.set_ylim(bottom=0)
    axes.legend(fontsize=8, loc="upper left")
    axes.grid(alpha=0.3)
    return figure_png(figure)


def mask_overlay(
    frames: np.ndarray,  # [K, H, W, 3] uint8
    masks: np.ndarray,  # [K, H, W] bool
    rgb: tuple[int, int, int],
    opacity: float = 0.5,
) -> np.ndarray:  # [K, H, W, 3] uint8
    """The frames with the masked pixels tinted by ``rgb``."""
    frames = np.asarray(frames)
    masks = np.asarray(masks, bool)
    assert frames.ndim == 4 and frames.shape[-1] == 3, f"frames are [K, H, W, 3], got {frames.shape}"
    assert masks.shape == frames.shape[:3], f"masks {masks.shape} must match frames {frames.shape[:3]}"
    tinted = frames.astype(np.float32)
    tinted[masks] = (1 - opacity) * tinted[masks] + opacity * np.asarray(rgb, np.float32)
    return np.clip(np.rint(tinted), 0, 255).astype(np.uint8)


def colour_range(values: np.ndarray, high: float = 99.0) -> tuple[float | None, float | None]:
    """(vmin, vmax) for a scalar picture: the 1st and ``high``-th percentiles of the finite ``values``, so
    that a few outliers do not wash out the rest; (None, None) when nothing is finite."""
    finite = values[np.isfinite(values)]
    if not finite.size:
        return None, None
    low, top = float(np.percentile(finite, 1)), float(np.percentile(finite, high))
    if top <= low:  # a constant picture: any range around its value
        pad = 0.05 * max(abs(low), 1.0)
        low, top = low - pad, top + pad
    return low, top


@dataclass(frozen=True)
class GridRow:
    """One row of :func:`image_grid`: RGB images, or scalar images drawn with ``cmap``."""

    label: str
    images: np.ndarray
    """[K, H, W, 3] uint8, or [K, H, W] float (NaN drawn grey)."""
    cmap: str | None = None
    vmin: float | None = None
    vmax: float | None = None
    colorbar: str = ""
    """Label of the colour bar of a scalar row ('' for none)."""


GRID_WIDTH_IN = 11.0
GRID_MARGINS_IN = {"left": 0.3, "right": 0.95, "top": 0.25, "bottom": 0.05, "gap": 0.06}
"""Margins of :func:`image_grid` (inches): row labels left, colour bars right, column titles on top."""


def image_grid(rows: list[GridRow], column_titles: list[str]) -> bytes:
    """Rows of images, one column per entry of ``column_titles`` (e.g. 'frame 12').

    Laid out by hand (fixed margins) rather than by matplotlib's constrained layout, which would
    draw each figure twice: grids are most of the report's pictures.
    """
    assert rows, "image_grid needs at least one row"
    count = len(column_titles)
    height, width = rows[0].images.shape[1:3]
    for row in rows:
        assert len(row.images) == count, f"row '{row.label}' has {len(row.images)} images for {count} columns"
    m = GRID_MARGINS_IN
    cell_w = (GRID_WIDTH_IN - m["left"] - m["right"] - m["gap"] * (count - 1)) / count
    cell_h = cell_w * height / width
    figure_h = m["top"] + m["bottom"] + len(rows) * cell_h + (len(rows) - 1) * m["gap"]
    figure = Figure(figsize=(GRID_WIDTH_IN, figure_h))

    def box(left_in: float, top_in: float, w_in: float, h_in: float) -> list[float]:  # inches from the top left -> figure fraction
        return [left_in / GRID_WIDTH_IN, 1 - (top_in + h_in) / figure_h, w_in / GRID_WIDTH_IN, h_in / figure_h]

    for r, row in enumerate(rows):
        top = m["top"] + r * (cell_h + m["gap"])
        drawn = None
        for c in range(count):
            panel = figure.add_axes(box(m["left"] + c * (cell_w + m["gap"]), top, cell_w, cell_h))
            if row.cmap is None:
                panel.imshow(row.images[c], aspect="auto")
            else:
                drawn = panel.imshow(np.asarray(row.images[c], np.float32), cmap=_colour_map(row.cmap),
                                     vmin=row.vmin, vmax=row.vmax, aspect="auto")
            panel.set_xticks([])
            panel.set_yticks([])
            if r == 0:
                panel.set_title(column_titles[c], fontsize=9, pad=3)
            if c == 0:
                panel.set_ylabel(row.label, fontsize=9)
        if drawn is not None and row.colorbar:
            # A little shorter than its row, so that the end labels of stacked bars do not touch.
            bar = figure.add_axes(box(GRID_WIDTH_IN - m["right"] + 0.08, top + 0.06 * cell_h, 0.12, 0.88 * cell_h))
            figure.colorbar(drawn, cax=bar).set_label(row.colorbar, fontsize=8)
            bar.tick_params(labelsize=8)
    return figure_png(figure)


def _colour_map(name: str):
    """A matplotlib colour map with NaN drawn mid-grey."""
    from matplotlib import colormaps

    return colormaps[name].with_extremes(bad="0.55")
