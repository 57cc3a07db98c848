"""TUM RGB-D list files, trajectories and timestamp association.

* ``rgb.txt`` / ``depth.txt``: lines ``timestamp filename`` (filename relative to the sequence
  folder); ``groundtruth.txt``: lines ``timestamp tx ty tz qx qy qz qw``. ``#`` starts a comment.
* Association of two timestamp lists (:func:`associate_nearest`) follows TUM's ``associate.py``:
  every pair closer than ``max_dt`` is a candidate, candidates are taken in order of increasing
  time difference, and each timestamp is used at most once.
* Poses at frame timestamps (:func:`interpolate_poses`): slerp/linear interpolation between the
  two bracketing ground-truth samples when both lie closer than ``max_dt`` to the frame; the
  nearest sample when only it does (first/last frame just outside the mocap span); uncovered otherwise.
* What is legal but likely a mistake (:func:`frame_list_warnings`): files in ``rgb/`` that
  ``rgb.txt`` does not list, and time steps far above the frame interval (dropped frames).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import pose_from_tum


@dataclass(frozen=True)
class ListEntry:
    """One line of a TUM list file."""

    timestamp: float
    """Seconds."""
    filename: str
    """Path relative to the sequence folder, as written in the file."""
    line: int
    """1-based line number in the list file (for error messages)."""


def _data_lines(path: Path, what: str) -> list[tuple[int, list[str]]]:
    """``(line number, fields)`` of the non-comment, non-empty lines of a text file."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputDataError(f"{what} {path} does not exist; the TUM layout needs it (see docs/ingest.md)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputDataError(f"{what} {path} cannot be read as text ({exc}); restore the file") from None
    rows = []
    for number, line in enumerate(text.splitlines(), start=1):
        content = line.split("#", 1)[0].strip()
        if content:
            rows.append((number, content.replace(",", " ").split()))
    return rows


def _check_increasing(timestamps: list[float], lines: list[int], path: Path) -> None:
    for i in range(1, len(timestamps)):
        if timestamps[i] <= timestamps[i - 1]:
            kind = "duplicate" if timestamps[i] == timestamps[i - 1] else "decreasing"
            raise InputDataError(
                f"{path}:{lines[i]}: {kind} timestamp {timestamps[i]:.6f} (line {lines[i - 1]} has {timestamps[i - 1]:.6f}); "
                "timestamps must strictly increase: sort the file and remove repeated lines"
            )


def parse_list_file(path: Path) -> list[ListEntry]:
    """Entries of ``rgb.txt``/``depth.txt``, checked: two fields per line, strictly increasing time."""
    entries = []
    for number, fields in _data_lines(path, "list file"):
        if len(fields) != 2:
            raise InputDataError(f"{path}:{number}: expected 'timestamp filename', got {len(fields)} fields; fix or remove the line")
        try:
            timestamp = float(fields[0])
        except ValueError:
            raise InputDataError(f"{path}:{number}: timestamp '{fields[0]}' is not a number; fix or remove the line") from None
        if not np.isfinite(timestamp):
            raise InputDataError(f"{path}:{number}: timestamp '{fields[0]}' is not finite; fix or remove the line")
        entries.append(ListEntry(timestamp, fields[1], number))
    _check_increasing([e.timestamp for e in entries], [e.line for e in entries], path)
    return entries


GAP_FACTOR = 3.0
"""A time step over this many median frame intervals is reported: frames were probably dropped there."""
LISTED_AT_MOST = 5
"""File names a warning lists before it says how many more there are."""


def unlisted_files(folder: Path, listed: Sequence[str]) -> list[Path]:
    """Files in ``folder`` (``rgb/``) that are not among the ``listed`` paths: the list file leaves them out."""
    named = {Path(name) for name in listed}
    return [p for p in sorted(folder.iterdir()) if p.is_file() and not p.name.startswith(".") and p not in named]


def timestamp_gaps(timestamps: np.ndarray, factor: float = GAP_FACTOR) -> list[int]:
    """Frames ``i`` whose time step from frame ``i - 1`` exceeds ``factor`` x the median step (``timestamps: [N]`` s, increasing)."""
    steps = np.diff(np.asarray(timestamps, np.float64))
    if len(steps) < 2:
        return []
    return [int(i) + 1 for i in np.flatnonzero(steps > factor * np.median(steps))]


def frame_list_warnings(root: Path, files: Sequence[str], timestamps: np.ndarray) -> list[str]:
    """One message per thing a user should hear about a sequence's frame list: files of ``root/rgb`` that
    ``rgb.txt`` leaves out, and each gap in the frames' ``timestamps`` ``[N]`` (``files`` are the frames' paths)."""
    messages = []
    if (root / "rgb.txt").is_file() and (root / "rgb").is_dir():
        left_out = unlisted_files(root / "rgb", files)
        if left_out:
            names = ", ".join(p.name for p in left_out[:LISTED_AT_MOST])
            more = f" and {len(left_out) - LISTED_AT_MOST} more" if len(left_out) > LISTED_AT_MOST else ""
            messages.append(f"{len(left_out)} file(s) in {root / 'rgb'} are not listed in {root / 'rgb.txt'} and were not "
                            f"ingested: {names}{more}; add them to rgb.txt if they belong to the sequence")
    steps = np.diff(np.asarray(timestamps, np.float64))
    gaps = timestamp_gaps(timestamps)
    for i in gaps[:LISTED_AT_MOST]:
        messages.append(f"source frames {i - 1} and {i} ({Path(files[i - 1]).name}, {Path(files[i]).name}) are {steps[i - 1]:.3f} s "
                        f"apart, {steps[i - 1] / np.median(steps):.0f}x the median frame interval of {np.median(steps):.4f} s: "
                        "frames are missing there, and tracking may lose the camera across the gap")
    if len(gaps) > LISTED_AT_MOST:
        messages.append(f"and {len(gaps) - LISTED_AT_MOST} more such gaps")
    return messages


def parse_trajectory_file(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``groundtruth.txt`` as ``(timestamps [M] float64, rows [M, 7] float64 tx ty tz qx qy qz qw)``."""
    timestamps, rows, lines = [], [], []
    for number, fields in _data_lines(path, "trajectory file"):
        if len(fields) != 8:
            raise InputDataError(
                f"{path}:{number}: expected 8 values 'timestamp tx ty tz qx qy qz qw', got {len(fields)}; fix or remove the line"
            )
        try:
            values = [float(v) for v in fields]
        except ValueError:
            raise InputDataError(f"{path}:{number}: a value is not a number ({' '.join(fields)}); fix or remove the line") from None
        quat_norm = float(np.linalg.norm(values[4:8]))
        if not np.all(np.isfinite(values)) or quat_norm < 1e-6:
            raise InputDataError(f"{path}:{number}: non-finite value or zero quaternion; fix or remove the line")
        timestamps.append(values[0])
        rows.append(values[1:])
        lines.append(number)
    _check_increasing(timestamps, lines, path)
    return np.asarray(timestamps, np.float64).reshape(-1), np.asarray(rows, np.float64).reshape(-1, 7)


def associate_nearest(query: np.ndarray, reference: np.ndarray, max_dt: float) -> np.ndarray:
    """One-to-one nearest-timestamp matching, TUM ``associate.py`` style.

    query: [N] float64 seconds, sorted; reference: [M] float64 seconds, sorted.
    Returns [N] int64: the index into ``reference`` matched to each query, -1 where none is
    within ``max_dt``.
    """
    query = np.asarray(query, np.float64)
    reference = np.asarray(reference, np.float64)
    assert query.ndim == 1 and reference.ndim == 1, f"timestamps are 1-D, got {query.shape} and {reference.shape}"
    # Candidates: each query against the references inside its +-max_dt window.
    lo = np.searchsorted(reference, query - max_dt, side="left")
    hi = np.searchsorted(reference, query + max_dt, side="right")
    pairs = [(abs(query[i] - reference[j]), i, j) for i in range(len(query)) for j in range(lo[i], hi[i])]
    pairs = [p for p in pairs if p[0] < max_dt]
    pairs.sort()
    matched = np.full(len(query), -1, np.int64)
    used = np.zeros(len(reference), bool)
    for _, i, j in pairs:
        if matched[i] < 0 and not used[j]:
            matched[i] = j
            used[j] = True
    return matched


def slerp_quaternions(q0: np.ndarray, q1: np.ndarray, fraction: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions.

    q0, q1: [N, 4] (x, y, z, w); fraction: [N] in [0, 1]. Returns [N, 4] unit quaternions on the
    shorter arc (q and -q are the same rotation, so q1 is flipped when the two point apart).
    """
    q0 = np.asarray(q0, np.float64)
    q1 = np.asarray(q1, np.float64)
    fraction = np.asarray(fraction, np.float64)[:, None]
    assert q0.shape == q1.shape and q0.shape[-1] == 4 and fraction.shape[0] == q0.shape[0], (q0.shape, q1.shape, fraction.shape)
    q0 = q0 / np.linalg.norm(q0, axis=1, keepdims=True)
    q1 = q1 / np.linalg.norm(q1, axis=1, keepdims=True)
    dot = np.sum(q0 * q1, axis=1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    angle = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_angle = np.sin(angle)
    # Nearly identical rotations: the slerp weights become 0/0; linear interpolation is exact enough.
    close = sin_angle < 1e-9
    safe_sin = np.where(close, 1.0, sin_angle)
    w0 = np.where(close, 1.0 - fraction, np.sin((1.0 - fraction) * angle) / safe_sin)
    w1 = np.where(close, fraction, np.sin(fraction * angle) / safe_sin)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def interpolate_poses(
    query: np.ndarray, timestamps: np.ndarray, rows: np.ndarray, max_dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth poses at frame timestamps (see the module docstring for the rule).

    query: [N] float64 frame times; timestamps: [M] sorted ground-truth times; rows: [M, 7]
    (tx ty tz qx qy qz qw). Returns ``(poses [N, 4, 4] float64 camera-to-world, covered [N] bool)``;
    uncovered poses are identity.
    """
    query = np.asarray(query, np.float64)
    timestamps = np.asarray(timestamps, np.float64)
    rows = np.asarray(rows, np.float64)
    assert query.ndim == 1 and timestamps.ndim == 1 and rows.shape == (len(timestamps), 7), (query.shape, timestamps.shape, rows.shape)
    poses = np.tile(np.eye(4), (len(query), 1, 1))
    covered = np.zeros(len(query), bool)
    if len(timestamps) == 0 or len(query) == 0:
        return poses, covered
    after = np.clip(np.searchsorted(timestamps, query, side="left"), 0, len(timestamps) - 1)
    before = np.clip(np.where(timestamps[after] > query, after - 1, after), 0, len(timestamps) - 1)
    gap_before = query - timestamps[before]
    gap_after = timestamps[after] - query
    bracketed = (gap_before >= 0) & (gap_after >= 0) & (gap_before < max_dt) & (gap_after < max_dt)
    span = timestamps[after] - timestamps[before]
    fraction = np.where(span > 0, gap_before / np.where(span > 0, span, 1.0), 0.0)
    translation = rows[before, :3] + fraction[:, None] * (rows[after, :3] - rows[before, :3])
    quaternion = slerp_quaternions(rows[before, 3:], rows[after, 3:], fraction)
    interpolated = np.concatenate([translation, quaternion], axis=1)
    # Not bracketed (outside the span or next to a gap): fall back to the nearest sample if close.
    nearest = np.where(np.abs(gap_before) <= np.abs(gap_after), before, after)
    near_enough = np.abs(query - timestamps[nearest]) < max_dt
    chosen = np.where(bracketed[:, None], interpolated, rows[nearest])
    covered = bracketed | near_enough
    poses[covered] = pose_from_tum(chosen[covered])
    return poses, covered
