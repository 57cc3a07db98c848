"""From a per-pixel motion probability map to a binary mask: Otsu per frame, then disk dilation.

Otsu always splits a map in two, even a flat or noise-only one; a frame where nothing moves must
give an empty mask, so :func:`binarize` first checks that the map has a confident, well separated
upper mode (see :class:`BinarizeConfig`; :func:`nothing_moves` is that rule alone, which the masks
stage also applies to the GMM's own probability before its refiner). Also the classical baseline's
probability map. The disk dilation is :func:`ggd_flow.metrics.masks.dilate`, the one the boundary
F-measure matches with.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ggd_flow.metrics.masks import dilate
from ggd_flow.motion.flow import cue_scale

OTSU_BINS = 256


@dataclass(frozen=True)
class BinarizeConfig:
    """When a probability map counts as "something moves"."""

    min_peak: float = 0.5
    """Empty mask unless some pixel has prob >= min_peak (is more likely moving than static)."""
    min_separation: float = 0.2
    """Empty mask when the Otsu classes' mean probabilities differ by less (flat/noise-only map)."""


def describe_rule(config: BinarizeConfig = BinarizeConfig()) -> str:
    """The thresholding rule of :func:`binarize` in words, from its constants (stored with the masks)."""
    return (
        f"Otsu per frame on prob ({OTSU_BINS} bins); empty when max(prob) < {config.min_peak} or the Otsu class "
        f"means differ by < {config.min_separation} (ggd_flow.motion.postprocess.binarize)"
    )


def otsu_split(prob: np.ndarray) -> tuple[float, float]:
    """Otsu on ``prob: [H, W]`` -> (threshold, between-class separation of the class means).

    256-bin histogram over the map's own range; the threshold is the centre of the last bin of
    the lower class, so the upper class is ``prob > threshold`` (skimage's convention). A constant
    map gives (its value, 0).
    """
    assert prob.ndim == 2, f"probability map must be [H, W], got shape {prob.shape}"
    values = prob.astype(np.float64).ravel()
    if not np.all(np.isfinite(values)):
        raise ValueError("probability map has NaN or infinite values")
    low, high = values.min(), values.max()
    if low == high:
        return float(low), 0.0
    counts, edges = np.histogram(values, bins=OTSU_BINS, range=(low, high))
    centres = (edges[:-1] + edges[1:]) / 2
    weight_low = np.cumsum(counts)  # pixels at or below each bin
    weight_high = np.cumsum(counts[::-1])[::-1]  # pixels at or above each bin
    mean_low = np.cumsum(counts * centres) / np.maximum(weight_low, 1)
    mean_high = (np.cumsum((counts * centres)[::-1]) / np.maximum(weight_high[::-1], 1))[::-1]
    # Split after bin i: lower class = bins <= i, upper class = bins > i.
    between = weight_low[:-1] * weight_high[1:] * (mean_low[:-1] - mean_high[1:]) ** 2
    split = int(np.argmax(between))
    return float(centres[split]), float(mean_high[split + 1] - mean_low[split])


def otsu_threshold(prob: np.ndarray) -> float:
    """Otsu threshold of ``prob: [H, W]``; the foreground is ``prob > threshold``."""
    return otsu_split(prob)[0]


def binarize(prob: np.ndarray, dilation_radius: int, config: BinarizeConfig = BinarizeConfig()) -> np.ndarray:
    """``prob: [H, W]`` in [0, 1] -> mask ``[H, W] bool``: Otsu, then disk dilation.

    Empty when ``prob.max() < config.min_peak`` or the Otsu split separates the class means by
    less than ``config.min_separation`` (nothing moves, whatever Otsu would say).
    """
    assert prob.ndim == 2, f"probability map must be [H, W], got shape {prob.shape}"
    if dilation_radius < 0:
        raise ValueError(f"dilation_radius must be >= 0, got {dilation_radius}")
    if not (prob.min() >= 0.0 and prob.max() <= 1.0):  # also catches NaN
        raise ValueError(f"probability map must lie in [0, 1], got values in [{prob.min()}, {prob.max()}]")
    threshold = moving_threshold(prob, config)
    if threshold is None:
        return np.zeros(prob.shape, bool)
    return dilate(prob > threshold, dilation_radius)


def moving_threshold(prob: np.ndarray, config: BinarizeConfig = BinarizeConfig()) -> float | None:
    """The Otsu threshold of ``prob: [H, W]``, or None where the nothing-moves rule holds
    (``prob.max() < config.min_peak`` or Otsu class means less than ``config.min_separation`` apart)."""
    if prob.max() < config.min_peak:
        return None
    threshold, separation = otsu_split(prob)
    return None if separation < config.min_separation else threshold


def nothing_moves(prob: np.ndarray, config: BinarizeConfig = BinarizeConfig()) -> bool:
    """Whether :func:`binarize` gives ``prob: [H, W]`` an empty mask by the nothing-moves rule."""
    assert prob.ndim == 2, f"probability map must be [H, W], got shape {prob.shape}"
    return moving_threshold(prob, config) is None


def regions_touching(
    mask: np.ndarray,  # [H, W] bool
    seeds: np.ndarray,  # [H, W] bool
) -> np.ndarray:  # [H, W] bool
    """The connected regions of ``mask`` (8-connected) that share at least one pixel with ``seeds``, whole."""
    assert mask.shape == seeds.shape and mask.ndim == 2, f"mask {mask.shape} and seeds {seeds.shape} must be one [H, W]"
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    touched = np.zeros(count, bool)
    touched[labels[mask & seeds]] = True
    touched[0] = False  # the background label
    return touched[labels]


def classical_motion_prob(residual: np.ndarray, half_cue: float = 0.5) -> np.ndarray:
    """The classical baseline's motion probability from ``residual: [H, W, 2]`` pixels -> ``[H, W] float32``.

    ``prob = clip(m / (2 * half_cue), 0, 1)`` with ``m`` the residual magnitude in cue units (1 % of the
    image diagonal): linear, so Otsu on it is Otsu on the magnitude, with outliers clipped at 1; a
    residual of ``half_cue`` units has prob 0.5, so the ``min_peak`` rule keeps a frame whose
    largest residual is under that empty.
    """
    assert residual.ndim == 3 and residual.shape[2] == 2, f"residual must be [H, W, 2], got {residual.shape}"
    assert half_cue > 0, f"half_cue must be > 0, got {half_cue}"
    magnitude = np.linalg.norm(residual.astype(np.float32), axis=-1) / cue_scale(residual.shape[:2])
    return np.clip(magnitude / (2.0 * half_cue), 0.0, 1.0).astype(np.float32)
