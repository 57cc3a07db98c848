"""Absolute trajectory error (ATE) the way evo's ``evo_ape`` computes it (translation part).

* Association (:func:`associate_timestamps`) follows evo 1.38's ``associate_trajectories``: the
  trajectory with fewer poses (the estimate when both have as many) is walked in order and each
  of its stamps takes the closest stamp of the other within ``max_difference`` (ties: the earlier
  stamp). Like evo, a stamp of the longer trajectory can serve two stamps of the shorter one that
  lie within ``2 * max_difference`` of each other; pairs are one-to-one whenever the shorter one
  is sampled more sparsely than that (below 50 Hz with evo's default 0.01 s).
* Alignment: Umeyama on the matched positions, estimate onto reference (``se3``: rotation and
  translation, ``sim3``: also scale, for monocular estimates; ``none``).
* Errors are ``|| p_ref - p_est_aligned ||`` in metres; ``std`` is the population deviation.

Pure numpy, no file I/O.
"""

from __future__ import annotations

import numpy as np

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import umeyama_alignment

ALIGNMENTS = ("se3", "sim3", "none")
MIN_PAIRS = 3
"""Fewest matched poses an evaluation accepts (Umeyama needs 3 non-collinear points)."""


def associate_timestamps(
    reference_times: np.ndarray,  # [N] float64 seconds
    estimate_times: np.ndarray,  # [M] float64 seconds
    max_difference: float = 0.01,
) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(ref_idx [K] int64, est_idx [K] int64)`` of matched poses, in the shorter's order."""
    reference = np.asarray(reference_times, np.float64)
    estimate = np.asarray(estimate_times, np.float64)
    assert reference.ndim == 1 and estimate.ndim == 1, f"timestamps are 1-D, got {reference.shape} and {estimate.shape}"
    if len(reference) == 0 or len(estimate) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    estimate_is_short = len(estimate) <= len(reference)
    short, long = (estimate, reference) if estimate_is_short else (reference, estimate)
    short_idx, long_idx = _closest_within(short, long, max_difference)
    return (long_idx, short_idx) if estimate_is_short else (short_idx, long_idx)


def _closest_within(short: np.ndarray, long: np.ndarray, max_difference: float) -> tuple[np.ndarray, np.ndarray]:
    """For each ``short [S]`` stamp, the closest ``long [L]`` stamp within ``max_difference``."""
    if np.all(np.diff(long) >= 0):
        # evo's binary search, comparisons kept in its order so duplicates and ties resolve alike.
        upper = np.minimum(np.searchsorted(long, short, side="right"), len(long) - 1)
        diff_upper = long[upper] - short
        diff_lower = np.where(upper > 0, short - long[np.maximum(upper - 1, 0)], np.inf)
        take_upper = (diff_upper <= max_difference) & (diff_upper < diff_lower)
        take_lower = ~take_upper & (diff_lower <= max_difference) & (diff_lower <= diff_upper)
        in_span = (short >= long[0] - max_difference) & (short <= long[-1] + max_difference)
        keep = in_span & (take_upper | take_lower)
        best = np.where(take_upper, upper, upper - 1)
        return np.flatnonzero(keep).astype(np.int64), best[keep].astype(np.int64)
    # Unsorted stamps: evo falls back to a linear search (first minimum wins).
    short_idx, long_idx = [], []
    for index, stamp in enumerate(short):
        diffs = np.abs(long - stamp)
        closest = int(np.argmin(diffs))
        if diffs[closest] <= max_difference:
            short_idx.append(index)
            long_idx.append(closest)
    return np.asarray(short_idx, np.int64), np.asarray(long_idx, np.int64)


def absolute_trajectory_error(
    reference_poses: np.ndarray,  # [K, 4, 4] float64 camera-to-world
    estimate_poses: np.ndarray,  # [K, 4, 4] float64 camera-to-world, matched to reference_poses
    align: str,
) -> dict:
    """ATE statistics (metres) after aligning the estimate onto the reference.

    Returns ``rmse, mean, median, std, min, max, sse`` (floats), ``pairs`` (K), ``align``,
    ``scale`` (the Sim(3) scale; 1.0 otherwise), ``errors`` (``[K]`` float64 per-pose errors) and the
    alignment itself, ``rotation`` ``[3, 3]`` and ``translation`` ``[3]``: an estimated position ``p``
    lands at ``scale * rotation @ p + translation`` (identity for ``none``).
    Raises ValueError for an unknown ``align`` or too few / degenerate positions.
    """
    reference = np.asarray(reference_poses, np.float64)
    estimate = np.asarray(estimate_poses, np.float64)
    assert reference.ndim == 3 and reference.shape[1:] == (4, 4), f"reference poses are [K, 4, 4], got {reference.shape}"
    assert estimate.shape == reference.shape, f"estimate poses must match reference {reference.shape}, got {estimate.shape}"
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {', '.join(ALIGNMENTS)}, got {align!r}")
    if len(reference) == 0:
        raise ValueError("absolute_trajectory_error needs at least one pose pair")
    ref_xyz = reference[:, :3, 3]
    est_xyz = estimate[:, :3, 3]
    rotation, translation, scale = np.eye(3), np.zeros(3), 1.0
    if align != "none":
        rotation, translation, scale = umeyama_alignment(est_xyz, ref_xyz, with_scale=align == "sim3")
        est_xyz = scale * est_xyz @ rotation.T + translation
    errors = np.linalg.norm(ref_xyz - est_xyz, axis=1)
    squared = errors**2
    return {
        "rmse": float(np.sqrt(np.mean(squared))),
        "mean": float(np.mean(errors)),
        "median": float(np.median(errors)),
        "std": float(np.std(errors)),
        "min": float(np.min(errors)),
        "max": float(np.max(errors)),
        "sse": float(np.sum(squared)),
        "pairs": int(len(errors)),
        "align": align,
        "scale": float(scale),
        "errors": errors,
        "rotation": rotation,
        "translation": translation,
    }


def evaluate_trajectory(
    reference: tuple[np.ndarray, np.ndarray],  # (timestamps [N] float64, poses [N, 4, 4] float64)
    estimate: tuple[np.ndarray, np.ndarray],  # (timestamps [M] float64, poses [M, 4, 4] float64)
    align: str = "sim3",
    max_difference: float = 0.01,
    *,
    reference_name: str = "the reference trajectory",
    estimate_name: str = "the estimated trajectory",
) -> dict:
    """Associate two timed trajectories by timestamp, then :func:`absolute_trajectory_error`.

    The result also holds which poses were matched: ``reference_indices`` and ``estimate_indices``
    (``[K]`` int64, in the order of ``errors``).
    Raises InputDataError, naming both trajectories, when fewer than ``MIN_PAIRS`` poses match
    or the matched positions cannot be aligned.
    """
    ref_times, ref_poses = (np.asarray(a, np.float64) for a in reference)
    est_times, est_poses = (np.asarray(a, np.float64) for a in estimate)
    assert ref_poses.shape == (len(ref_times), 4, 4), f"reference: {ref_times.shape} stamps vs poses {ref_poses.shape}"
    assert est_poses.shape == (len(est_times), 4, 4), f"estimate: {est_times.shape} stamps vs poses {est_poses.shape}"
    ref_idx, est_idx = associate_timestamps(ref_times, est_times, max_difference)
    if len(ref_idx) < MIN_PAIRS:
        raise InputDataError(
            f"only {len(ref_idx)} of the {len(est_times)} poses of {estimate_name} match a pose of {reference_name} "
            f"within {max_difference} s (at least {MIN_PAIRS} are needed); check that both use the same clock, "
            "or allow a larger time difference"
        )
    try:
        result = absolute_trajectory_error(ref_poses[ref_idx], est_poses[est_idx], align)
    except ValueError as exc:
        raise InputDataError(f"cannot align {estimate_name} to {reference_name}: {exc}") from None
    return {**result, "reference_indices": ref_idx, "estimate_indices": est_idx}


def path_length(poses: np.ndarray) -> float:  # poses: [N, 4, 4] float64
    """Length (metres) of the polyline through the camera centres."""
    poses = np.asarray(poses, np.float64)
    assert poses.ndim == 3 and poses.shape[1:] == (4, 4), f"poses are [N, 4, 4], got {poses.shape}"
    return float(np.sum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)))
