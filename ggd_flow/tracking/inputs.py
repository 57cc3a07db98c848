"""Per-frame inputs of the tracker, chosen by its config: the static weight S and the depth prior.

Arrays come in opened (lazy zarr arrays or anything indexable by frame); frames are read one at a time.
"""

from __future__ import annotations

from typing import Any, Iterator

import numpy as np

from ggd_flow.errors import CatalogError, InputDataError
from ggd_flow.tracking.config import TrackingConfig


def _check_shape(array: Any, shape: tuple[int, int, int], what: str, seq: str) -> None:
    if tuple(array.shape) != tuple(shape):
        raise InputDataError(f"sequence '{seq}': {what} is {tuple(array.shape)} but the frames are {tuple(shape)}; re-run its stage")


def static_weight_frames(
    config: TrackingConfig,
    seq: str,
    shape: tuple[int, int, int],  # (N, H, W) of the frames
    masks: Any | None,  # the masks stage's group (prob [N, H, W] float16, mask [N, H, W] bool), for masks: gmm
    gt_masks: Any | None,  # [N, H, W] bool, for masks: gt
) -> Iterator[np.ndarray]:
    """S = 1 - M per frame, ``[H, W] float32`` in [0, 1] (``static_floor`` is applied by the tracker).

    Missing or mis-shaped sources are refused here, before any frame is read.
    """
    count, height, width = shape
    if config.masks == "none":
        return (np.ones((height, width), np.float32) for _ in range(count))
    if config.masks == "gt":
        if gt_masks is None:
            raise CatalogError(f"tracking.masks is gt but sequence '{seq}' has no ground-truth masks; use gmm or none")
        _check_shape(gt_masks, shape, "gt_masks", seq)
        return ((~np.asarray(gt_masks[index], bool)).astype(np.float32) for index in range(count))
    if masks is None:
        raise InputDataError(f"sequence '{seq}' has no motion masks; run: ggd-flow run --stage masks --seq {seq}")
    name = "prob" if config.static_weight == "prob" else "mask"
    array = masks[name]
    _check_shape(array, shape, f"masks/{name}", seq)
    if name == "prob":
        return (1.0 - np.asarray(array[index], np.float32) for index in range(count))
    return ((~np.asarray(array[index], bool)).astype(np.float32) for index in range(count))


def relative_prior(config: TrackingConfig, network_depth: Any | None) -> bool:
    """True when the prior is the depth stage's relative output (inverse depth up to a scale and shift per frame,
    ``depth.head: relative``), which the tracker aligns itself; False for a prior in metres, or none."""
    if config.depth_prior != "network":
        return False
    if network_depth is None:
        raise InputDataError("tracking.depth_prior is network but the depth stage's output is missing; run: "
                             "ggd-flow run --stage depth")
    output = dict(network_depth.attrs).get("output")
    if output not in ("relative", "metric"):
        raise InputDataError(f"the depth stage's output says output={output!r}, not relative or metric; re-run: "
                             "ggd-flow run --stage depth --force")
    return output == "relative"


def prior_depth_frames(
    config: TrackingConfig,
    seq: str,
    shape: tuple[int, int, int],
    gt_depth: Any | None,  # [N, H, W] float32 metres, for depth_prior: gt
    source_files: list[str],
    network_depth: Any | None = None,  # [N, H, W] float32, the depth stage's output, for depth_prior: network
) -> Iterator[np.ndarray] | None:
    """D_est per frame, ``[H, W] float32`` (0 unknown), or None without a prior: metres, except for a relative
    network prior (:func:`relative_prior`), whose frames are its relative inverse depth as stored."""
    if config.depth_prior == "none":
        return None
    if config.depth_prior == "network":
        relative_prior(config, network_depth)  # refuses a missing or unlabelled array
        _check_shape(network_depth, shape, "the depth stage's output", seq)
        return (np.asarray(network_depth[index], np.float32) for index in range(shape[0]))
    if config.depth_prior == "gt":
        if gt_depth is None:
            raise CatalogError(
                f"tracking.depth_prior is gt but sequence '{seq}' has no depth (no depth.txt / depth images); "
                "use none, or external with tracking.depth_prior_path"
            )
        _check_shape(gt_depth, shape, "gt_depth", seq)
        return (np.asarray(gt_depth[index], np.float32) for index in range(shape[0]))
    from ggd_flow.io.external_depth import external_depth_frames

    return external_depth_frames(config.external_depth_path(seq), source_files, shape[1:])
