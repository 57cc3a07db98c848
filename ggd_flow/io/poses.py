"""Pose tables on disk: one reader and one writer, whichever of the two formats a file uses.

* ``.parquet``: columns ``index`` int64, ``timestamp`` float64 (s), ``tx ty tz qx qy qz qw``
  (camera-to-world), one row per pose: ``gt_poses.parquet``.
* anything else: a TUM trajectory, lines ``timestamp tx ty tz qx qy qz qw`` with ``#`` comments:
  ``trajectory.txt``, ``groundtruth.txt``.

:func:`pose_columns` and :func:`poses_from_columns` are the same two layouts for a table held in
memory (a dict of columns or a DataFrame), for stages that load and save through the catalog.
Poses follow :mod:`ggd_flow.geometry`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import pose_from_tum, pose_to_tum
from ggd_flow.io.tum import parse_trajectory_file

POSE_COLUMNS = ("tx", "ty", "tz", "qx", "qy", "qz", "qw")
"""The pose columns of a table, in TUM's order."""
TUM_HEADER = "timestamp tx ty tz qx qy qz qw (camera-to-world)"
"""The comment line :func:`write_poses` puts at the top of a TUM trajectory."""


def _check(timestamps: np.ndarray, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    timestamps = np.asarray(timestamps, np.float64)
    poses = np.asarray(poses, np.float64)
    assert timestamps.ndim == 1 and poses.shape == (len(timestamps), 4, 4), (
        f"timestamps are [N] and poses [N, 4, 4], got {timestamps.shape} and {poses.shape}"
    )
    return timestamps, poses


def pose_columns(timestamps: np.ndarray, poses: np.ndarray) -> dict[str, np.ndarray]:
    """The columns ``index, timestamp, tx .. qw`` of a pose table.

    timestamps: [N] float64 seconds; poses: [N, 4, 4] camera-to-world.
    """
    timestamps, poses = _check(timestamps, poses)
    rows = pose_to_tum(poses)  # [N, 7]
    columns = {"index": np.arange(len(timestamps), dtype=np.int64), "timestamp": timestamps}
    columns.update({name: rows[:, i] for i, name in enumerate(POSE_COLUMNS)})
    return columns


def poses_from_columns(table: Mapping, where: str = "pose table") -> tuple[np.ndarray, np.ndarray]:
    """``(timestamps [N] float64, poses [N, 4, 4] float64)`` from a table with the columns of :func:`pose_columns`."""
    missing = [name for name in ("timestamp",) + POSE_COLUMNS if name not in table]
    if missing:
        raise InputDataError(f"{where} lacks the column(s) {missing}; a pose table has timestamp, {' '.join(POSE_COLUMNS)}")
    rows = np.stack([np.asarray(table[name], np.float64) for name in POSE_COLUMNS], axis=1)  # [N, 7]
    return np.asarray(table["timestamp"], np.float64), pose_from_tum(rows)


def write_poses(path: Path, timestamps: np.ndarray, poses: np.ndarray, header: str = TUM_HEADER, decimals: int = 6) -> Path:
    """Write a pose table to ``path`` in the format its suffix names (see the module docstring).

    For TUM text: ``header`` (lines, each written after ``# ``) and ``decimals`` of the pose values
    (timestamps always get 6, microseconds).
    """
    import pandas as pd

    path = Path(path)
    timestamps, poses = _check(timestamps, poses)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".parquet":
        pd.DataFrame(pose_columns(timestamps, poses)).to_parquet(path, index=False)
    else:
        rows = np.concatenate([timestamps[:, None], pose_to_tum(poses)], axis=1)
        np.savetxt(path, rows, fmt=["%.6f"] + [f"%.{decimals}f"] * 7, header=header)
    return path


def read_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(timestamps [N] float64, poses [N, 4, 4] float64 camera-to-world)`` from a file :func:`write_poses`
    writes (or any TUM trajectory, checked line by line)."""
    path = Path(path)
    if path.suffix == ".parquet":
        import pandas as pd

        return poses_from_columns(pd.read_parquet(path), where=str(path))
    timestamps, rows = parse_trajectory_file(path)
    return timestamps, pose_from_tum(rows)
