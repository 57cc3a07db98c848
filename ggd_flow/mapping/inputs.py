"""Per-keyframe inputs of the mapper, chosen by its config: the dynamic mask M and the depth D_est.

Arrays come in opened (lazy zarr arrays or anything indexable by frame) and are read one frame at a time.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.mapping.config import MappingConfig


def dynamic_mask_source(
    config: MappingConfig,
    seq: str,
    shape: tuple[int, int, int],  # (N, H, W) of the frames
    masks: Any | None,  # the masks stage's group (mask [N, H, W] bool), for masks: gmm
    gt_masks: Any | None,  # [N, H, W] bool, for masks: gt
):
    """A function ``frame -> [H, W] bool`` M (True = moving), checked before any frame is read."""
    count, height, width = shape
    if config.masks == "none":
        return lambda frame: np.zeros((height, width), bool)
    if config.masks == "gt":
        if gt_masks is None:
            raise CatalogError(f"mapping.masks is gt but sequence '{seq}' has no ground-truth masks; use gmm or none")
        array, what = gt_masks, "gt_masks"
    else:
        if masks is None:
            raise InputDataError(f"sequence '{seq}' has no motion masks; run: ggd-flow run --stage masks --seq {seq}")
        array, what = masks["mask"], "masks/mask"
    if tuple(array.shape) != tuple(shape):
        raise InputDataError(f"sequence '{seq}': {what} is {tuple(array.shape)} but the frames are {tuple(shape)}; re-run its stage")
    return lambda frame: np.asarray(array[frame], bool)


def upsample_keyframe_depth(
    inverse_depth: np.ndarray,  # [Hg, Wg] 1 / z on the tracker's grid
    confidence: np.ndarray,  # [Hg, Wg] >= 0 (0: unobserved)
    size: tuple[int, int],  # (H, W) of the frames
) -> np.ndarray:  # [H, W] float32 z, 0 where unknown
    """The tracked keyframe depth at every pixel: bilinear upsampling of the inverse depth.

    The grid sample (i, j) sits at pixel ``stride (j + 1/2) - 1/2`` (the track stage's ``grid_pixels``), which
    is exactly where ``align_corners=False`` interpolation puts it. A pixel is known only when all four grid
    samples around it were observed (confidence > 0) with a positive inverse depth: unobserved samples (under
    the dynamic mask, outside every other view) do not bleed into their neighbours.
    """
    assert inverse_depth.shape == confidence.shape and inverse_depth.ndim == 2, (
        f"inverse_depth and confidence are [Hg, Wg], got {inverse_depth.shape} and {confidence.shape}"
    )
    known = ((confidence > 0) & (inverse_depth > 0) & np.isfinite(inverse_depth)).astype(np.float32)
    grids = torch.from_numpy(np.stack([np.where(known > 0, inverse_depth, 0.0).astype(np.float32), known]))[None]
    inverse, coverage = F.interpolate(grids, size=size, mode="bilinear", align_corners=False)[0].numpy()
    valid = coverage > 1.0 - 1e-4
    return np.where(valid, 1.0 / np.where(valid, inverse, 1.0), 0.0).astype(np.float32)
