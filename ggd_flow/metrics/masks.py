"""Mask quality against ground truth: DAVIS region similarity J and boundary F-measure.

Definitions follow the DAVIS 2016 benchmark (Perazzi et al., CVPR 2016):

* J is the intersection over union of the predicted and true foreground; two empty masks agree
  perfectly (J = 1).
* F compares the one-pixel boundaries of the two masks. A boundary pixel of one mask is matched
  when a boundary pixel of the other lies within a disk of radius ``ceil(bound_th * diagonal)``
  pixels (``bound_th >= 1`` is a radius in pixels); precision is the matched fraction of the
  predicted boundary, recall that of the true boundary, and F their harmonic mean. With one
  boundary empty, precision (or recall) of the empty side is 1 and the other 0; both empty: F = 1.
"""

from __future__ import annotations

import math
from typing import Iterable

import cv2
import numpy as np
import pandas as pd

FRAME_COLUMNS = ("index", "J", "F", "pred_fraction", "gt_fraction")
RECALL_THRESHOLD = 0.5
"""DAVIS recall: fraction of frames whose score exceeds this."""
BOUNDARY_THRESHOLD = 0.008
"""DAVIS 2016 ``bound_th``: boundary matching tolerance as a fraction of the image diagonal."""


def _check_pair(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred, gt = np.asarray(pred), np.asarray(gt)
    if pred.ndim != 2 or pred.shape != gt.shape:
        raise ValueError(f"masks must be [H, W] of the same size, got prediction {pred.shape} and ground truth {gt.shape}")
    return pred.astype(bool), gt.astype(bool)


def jaccard(pred: np.ndarray, gt: np.ndarray) -> float:
    """Region similarity of ``pred, gt: [H, W] bool``; 1.0 when both are empty."""
    pred, gt = _check_pair(pred, gt)
    union = np.count_nonzero(pred | gt)
    if union == 0:
        return 1.0
    return np.count_nonzero(pred & gt) / union


def disk(radius: int) -> np.ndarray:
    """Disk structuring element ``[2r+1, 2r+1] uint8``: offsets with ``dx^2 + dy^2 <= r^2``."""
    assert radius >= 0, f"disk radius must be >= 0, got {radius}"
    offsets = np.arange(-radius, radius + 1)
    return (offsets[:, None] ** 2 + offsets[None, :] ** 2 <= radius**2).astype(np.uint8)


def dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    """``mask: [H, W] bool`` dilated by a disk of ``radius`` pixels (0: unchanged) -> ``[H, W] bool``.

    The one disk dilation of the project: the boundary F-measure matches boundaries with it and
    ``ggd_flow.motion.postprocess.binarize`` grows the masks with it.
    """
    assert mask.ndim == 2, f"mask must be [H, W], got shape {mask.shape}"
    if radius == 0:
        return mask.astype(bool)
    return cv2.dilate(mask.astype(np.uint8), disk(radius)).astype(bool)


def mask_boundary(mask: np.ndarray) -> np.ndarray:
    """One-pixel boundary ``[H, W] bool`` of ``mask: [H, W] bool`` (DAVIS/Berkeley ``seg2bmap``).

    A pixel is on the boundary when it differs from its right, lower or lower-right neighbour;
    in the last row only the right neighbour counts, in the last column only the lower one, and
    the bottom-right pixel is never a boundary. The boundary sits half a pixel towards the origin.
    """
    assert mask.ndim == 2, f"mask must be [H, W], got shape {mask.shape}"
    mask = mask.astype(bool)
    right = np.zeros_like(mask)
    below = np.zeros_like(mask)
    below_right = np.zeros_like(mask)
    right[:, :-1] = mask[:, 1:]
    below[:-1, :] = mask[1:, :]
    below_right[:-1, :-1] = mask[1:, 1:]
    boundary = (mask ^ right) | (mask ^ below) | (mask ^ below_right)
    boundary[-1, :] = mask[-1, :] ^ right[-1, :]
    boundary[:, -1] = mask[:, -1] ^ below[:, -1]
    boundary[-1, -1] = False
    return boundary


def boundary_tolerance(frame_hw: tuple[int, int], bound_th: float = BOUNDARY_THRESHOLD) -> int:
    """Matching radius in pixels: ``bound_th`` pixels if >= 1, else ``ceil(bound_th * diagonal)``."""
    if bound_th >= 1:
        return int(bound_th)
    return int(math.ceil(bound_th * math.hypot(frame_hw[0], frame_hw[1])))


def boundary_precision_recall(pred: np.ndarray, gt: np.ndarray, bound_th: float = BOUNDARY_THRESHOLD) -> tuple[float, float]:
    """Boundary (precision, recall) of ``pred`` against ``gt``, both ``[H, W] bool``."""
    pred, gt = _check_pair(pred, gt)
    pred_boundary, gt_boundary = mask_boundary(pred), mask_boundary(gt)
    n_pred, n_gt = np.count_nonzero(pred_boundary), np.count_nonzero(gt_boundary)
    if n_pred == 0 or n_gt == 0:
        # An empty boundary has nothing wrong in it (score 1) and finds nothing of the other (0).
        return (1.0 if n_pred == 0 else 0.0), (1.0 if n_gt == 0 else 0.0)
    radius = boundary_tolerance(pred.shape, bound_th)
    precision = np.count_nonzero(pred_boundary & dilate(gt_boundary, radius)) / n_pred
    recall = np.count_nonzero(gt_boundary & dilate(pred_boundary, radius)) / n_gt
    return precision, recall


def boundary_f_measure(pred: np.ndarray, gt: np.ndarray, bound_th: float = BOUNDARY_THRESHOLD) -> float:
    """DAVIS boundary F-measure of ``pred, gt: [H, W] bool``; 1.0 when both are empty."""
    precision, recall = boundary_precision_recall(pred, gt, bound_th)
    if precision + recall == 0:
        return 0.0
    return 2 * precision * recall / (precision + recall)


def frame_scores(pred: np.ndarray, gt: np.ndarray, bound_th: float = BOUNDARY_THRESHOLD) -> dict:
    """J, F and the foreground fractions of one frame (``pred, gt: [H, W] bool``)."""
    pred, gt = _check_pair(pred, gt)
    return {
        "J": jaccard(pred, gt),
        "F": boundary_f_measure(pred, gt, bound_th),
        "pred_fraction": float(pred.mean()),
        "gt_fraction": float(gt.mean()),
    }


def summarise_frames(table: pd.DataFrame) -> dict:
    """Sequence summary of a per-frame table: means and DAVIS recalls of J and F (NaN when empty)."""
    if len(table) == 0:
        nan = float("nan")
        return {"frames": 0, "J_mean": nan, "F_mean": nan, "J_recall": nan, "F_recall": nan}
    return {
        "frames": int(len(table)),
        "J_mean": float(table["J"].mean()),
        "F_mean": float(table["F"].mean()),
        "J_recall": float((table["J"] > RECALL_THRESHOLD).mean()),
        "F_recall": float((table["F"] > RECALL_THRESHOLD).mean()),
    }


def empty_frame_table() -> pd.DataFrame:
    """A per-frame table with no rows and the right column types."""
    return pd.DataFrame(
        {
            "index": pd.Series(dtype=np.int64),
            "J": pd.Series(dtype=np.float64),
            "F": pd.Series(dtype=np.float64),
            "pred_fraction": pd.Series(dtype=np.float64),
            "gt_fraction": pd.Series(dtype=np.float64),
        }
    )


def sequence_scores(
    preds: Iterable[np.ndarray], gts: Iterable[np.ndarray], indices: Iterable[int] | None = None, bound_th: float = BOUNDARY_THRESHOLD
) -> tuple[pd.DataFrame, dict]:
    """Score a sequence frame by frame: ``preds``, ``gts`` yield ``[H, W] bool`` masks in step.

    Streams (one pair of masks at a time). ``indices`` are the frame indices to record
    (default 0, 1, ...). Returns the per-frame table (columns ``FRAME_COLUMNS``) and
    :func:`summarise_frames` of it.
    """
    pairs = zip(preds, gts, strict=True)
    numbered = enumerate(pairs) if indices is None else zip(indices, pairs, strict=True)
    rows = []
    try:
        for index, (pred, gt) in numbered:
            rows.append({"index": int(index), **frame_scores(pred, gt, bound_th)})
    except ValueError as error:
        if "zip()" in str(error):
            raise ValueError(f"predicted masks, ground-truth masks and indices differ in number ({error})") from None
        raise
    table = pd.DataFrame(rows, columns=list(FRAME_COLUMNS)).astype(empty_frame_table().dtypes.to_dict())
    return table, summarise_frames(table)


def summarise_mask_metrics(tables: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """One row per sequence (``sequence, frames, J_mean, F_mean, J_recall, F_recall``) plus ``overall``.

    ``overall`` averages the sequence means (DAVIS reports the mean over sequences), skipping
    sequences without scored frames.
    """
    rows = [{"sequence": seq, **summarise_frames(table)} for seq, table in sorted(tables.items())]
    scored = [row for row in rows if row["frames"] > 0]
    overall = {"sequence": "overall", "frames": int(sum(row["frames"] for row in scored))}
    for key in ("J_mean", "F_mean", "J_recall", "F_recall"):
        overall[key] = float(np.mean([row[key] for row in scored])) if scored else float("nan")
    columns = ["sequence", "frames", "J_mean", "F_mean", "J_recall", "F_recall"]
    return pd.DataFrame(rows + [overall], columns=columns)
