"""Dense correspondences between two frames on the solver's grid, with a confidence per grid point.

The default source is classical: the flow stage's DIS estimator run both ways, the forward flow
averaged over each grid cell, and a forward-backward consistency confidence. Any object with the
same ``__call__`` (two grey frames in, ``Correspondences`` out) can replace it, e.g. a learned flow.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import cv2
import numpy as np

from ggd_flow.motion.flow import FlowEstimator


class Correspondences(NamedTuple):
    """Where each grid point of frame i lands in frame j."""

    target: np.ndarray  # [Hg, Wg, 2] float32, pixel (u, v) in frame j
    confidence: np.ndarray  # [Hg, Wg] float32 in [0, 1]; 0 where the target leaves the image


class CorrespondenceSource(Protocol):
    def __call__(self, gray_i: np.ndarray, gray_j: np.ndarray) -> tuple[Correspondences, Correspondences]:
        """``gray_i, gray_j: [H, W] uint8`` -> (i -> j, j -> i) correspondences on the grid."""


def grid_pixels(frame_hw: tuple[int, int], stride: int) -> np.ndarray:
    """Centres ``[Hg, Wg, 2] float32`` (u, v) of the ``stride`` x ``stride`` cells that tile the frame.

    A cell's flow is the mean over its pixels, which is the flow at its centre for smooth flow.
    """
    height, width = frame_hw
    rows, cols = height // stride, width // stride
    assert rows >= 1 and cols >= 1, f"a {frame_hw} frame has no {stride}-pixel grid cell"
    us = np.arange(cols, dtype=np.float32) * stride + (stride - 1) / 2.0
    vs = np.arange(rows, dtype=np.float32) * stride + (stride - 1) / 2.0
    grid_u, grid_v = np.meshgrid(us, vs)
    return np.stack([grid_u, grid_v], axis=-1)


def pool_to_cells(image: np.ndarray, stride: int) -> np.ndarray:
    """Mean of ``image [H, W, ...]`` over each grid cell -> ``[Hg, Wg, ...]`` float32 (the border remainder is dropped)."""
    rows, cols = image.shape[0] // stride, image.shape[1] // stride
    cropped = np.asarray(image[: rows * stride, : cols * stride], np.float32)
    return cropped.reshape(rows, stride, cols, stride, *image.shape[2:]).mean(axis=(1, 3))


def sample_bilinear(image: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``image [H, W, C] float32`` at ``points [..., 2]`` (u, v) -> ``[..., C]``, border values outside."""
    flat = points.reshape(-1, 1, 2).astype(np.float32)
    sampled = cv2.remap(image, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return sampled.reshape(*points.shape[:-1], image.shape[2])


def consistent_correspondences(
    forward: np.ndarray,  # [H, W, 2] float32, flow i -> j
    backward: np.ndarray,  # [H, W, 2] float32, flow j -> i
    stride: int,
    sigma: float,
) -> Correspondences:
    """Grid correspondences i -> j from two dense flows, confidence from their round trip."""
    assert forward.shape == backward.shape and forward.shape[2] == 2, f"flows must be [H, W, 2], got {forward.shape}, {backward.shape}"
    height, width = forward.shape[:2]
    source = grid_pixels((height, width), stride)
    target = source + pool_to_cells(forward, stride)
    back = sample_bilinear(backward, target)
    round_trip = np.linalg.norm(target + back - source, axis=-1)
    confidence = 1.0 / (1.0 + (round_trip / sigma) ** 2)
    inside = (target[..., 0] >= 0) & (target[..., 0] <= width - 1) & (target[..., 1] >= 0) & (target[..., 1] <= height - 1)
    return Correspondences(target.astype(np.float32), np.where(inside, confidence, 0.0).astype(np.float32))


class DisCorrespondences:
    """The default correspondence source: DIS both ways, forward-backward consistency."""

    def __init__(self, stride: int, sigma: float, preset: str = "medium", finest_scale: int | None = None):
        self.stride = stride
        self.sigma = sigma
        self.flow = FlowEstimator(preset, finest_scale)

    def __call__(self, gray_i: np.ndarray, gray_j: np.ndarray) -> tuple[Correspondences, Correspondences]:
        forward = self.flow(gray_i, gray_j)
        backward = self.flow(gray_j, gray_i)
        return (
            consistent_correspondences(forward, backward, self.stride, self.sigma),
            consistent_correspondences(backward, forward, self.stride, self.sigma),
        )
