"""Ingesting one raw sequence: its frames undistorted and resized into frame-chunked zarr arrays,
one frame at a time, with its ground truth at the frame timestamps (see docs/ingest.md).

:func:`ingest_sequence` writes to the paths it is given (the ``ingest`` stage gives it the
engine's temporary outputs): ``frames`` (``[N, H, W, 3]`` uint8 zarr), ``frames_index``
(index, timestamp, source file), and when the source has them ``gt_poses`` (a pose table, see
:mod:`ggd_flow.io.poses`), ``gt_depth`` (``[N, H, W]`` float32 metres) and ``gt_masks``
(``[N, H, W]`` bool). Bad frames fail the ingest, or with ``skip_bad_frames`` are dropped and
listed with their reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ggd_flow.errors import InputDataError
from ggd_flow.geometry import intrinsics_to_attrs
from ggd_flow.io.camera import nominal_camera
from ggd_flow.io.images import FrameRectifier, target_size
from ggd_flow.io.poses import write_poses
from ggd_flow.io.sources import RawFrame, SourceSequence
from ggd_flow.io.spec import IngestConfig
from ggd_flow.io.tum import interpolate_poses
from ggd_flow.zarr_arrays import create_zarr_array


@dataclass(frozen=True)
class IngestPaths:
    """Where :func:`ingest_sequence` writes each output (absent optional ones are not created)."""

    frames: Path
    frames_index: Path
    gt_poses: Path
    gt_depth: Path
    gt_masks: Path


class FrameWriter:
    """The zarr outputs, created at the first good frame (its size fixes the camera's size when the
    calibration does not state it) and shrunk to the frames kept at the end."""

    def __init__(self, paths: IngestPaths, source: SourceSequence, first: RawFrame, resolution, capacity: int):
        first_size = first.color.shape[:2]
        camera = source.camera if source.camera is not None else nominal_camera(*first_size)
        if camera.size is None:
            camera = camera.with_size(*first_size)
        elif camera.size != first_size:
            raise InputDataError(
                f"{first.record.source_file}: image is {first_size[1]}x{first_size[0]} but camera '{camera.name}' is calibrated "
                f"for {camera.width}x{camera.height}; use a camera file for this image size"
            )
        self.in_size = first_size
        self.first_file = first.record.source_file
        self.rectifier = FrameRectifier(camera, target_size(first_size, resolution))
        height, width = self.rectifier.out_size
        common = {"size": [height, width], "original_size": list(first_size), **intrinsics_to_attrs(self.rectifier.intrinsics)}
        self.frames = create_zarr_array(
            paths.frames,
            None,
            (capacity, height, width, 3),
            "uint8",
            {
                **common,
                "meaning": "RGB colour of each pixel, undistorted and resized",
                "range": [0, 255],
                "source": source.source,
                "source_path": str(source.path),
                "camera": camera.name,
                "distortion": list(camera.distortion),
                # Distorted cameras are undistorted into the largest view with data at every pixel.
                "undistortion": "cropped to the valid region (OpenCV alpha=0)" if camera.has_distortion else "none needed",
            },
            dimension_names=("frame", "y", "x", "rgb"),
        )
        self.depth = self.masks = None
        if source.has_depth:
            self.depth = create_zarr_array(paths.gt_depth, None, (capacity, height, width), "float32",
                                           {**common, "units": "metres", "unknown": 0.0,
                                            "meaning": "ground-truth depth along the optical axis (z); 0 = no measurement"},
                                           dimension_names=("frame", "y", "x"))
        if source.has_masks:
            self.masks = create_zarr_array(paths.gt_masks, None, (capacity, height, width), "bool",
                                           {**common, "meaning": "True = the pixel belongs to an independently moving object (ground truth)"},
                                           dimension_names=("frame", "y", "x"))

    def size_problem(self, raw: RawFrame) -> InputDataError | None:
        """An error for a frame whose size differs from the first frame's (None when it matches)."""
        sizes = [("image", raw.color)] + [(kind, a) for kind, a in (("depth image", raw.depth), ("mask", raw.mask)) if a is not None]
        for kind, array in sizes:
            if array.shape[:2] != self.in_size:
                return InputDataError(
                    f"{raw.record.source_file}: {kind} is {array.shape[1]}x{array.shape[0]}, but the sequence's first frame "
                    f"({self.first_file}) is {self.in_size[1]}x{self.in_size[0]}; all frames must share one size "
                    "(resize them, or set ingest.skip_bad_frames to drop the odd ones)",
                    frame=raw.position,
                )
        return None

    def write(self, slot: int, raw: RawFrame) -> None:
        self.frames[slot] = self.rectifier.color(raw.color)
        if self.depth is not None and raw.depth is not None:
            self.depth[slot] = self.rectifier.nearest(raw.depth)
        if self.masks is not None:
            self.masks[slot] = self.rectifier.nearest(raw.mask)

    def finish(self, count: int) -> None:
        for array in (self.frames, self.depth, self.masks):
            if array is not None:
                array.resize((count,) + tuple(array.shape[1:]))


def ground_truth_poses(source: SourceSequence, timestamps: np.ndarray, config: IngestConfig) -> tuple[np.ndarray | None, dict[int, str]]:
    """Ground-truth poses ``[N, 4, 4]`` at the frame ``timestamps`` ``[N]`` (None without ground truth),
    and the frames they do not cover with the reason, ``{position: reason}``.

    Uncovered frames fail unless ``config.skip_bad_frames``.
    """
    if source.gt_rows is None:
        return None, {}
    poses, covered = interpolate_poses(timestamps, source.gt_timestamps, source.gt_rows, config.assoc_max_dt)
    uncovered = np.flatnonzero(~covered)
    if len(uncovered) and not config.skip_bad_frames:
        first = int(uncovered[0])
        raise InputDataError(
            f"{source.gt_file} does not cover frame {first} (timestamp {timestamps[first]:.6f}, {source.frames[first].source_file}): "
            f"no pose within {config.assoc_max_dt} s ({len(uncovered)} of {len(timestamps)} frames uncovered; ground truth spans "
            f"{source.gt_timestamps[0]:.6f}..{source.gt_timestamps[-1]:.6f}); trim the frame list to that span, raise "
            "ingest.assoc_max_dt, or set ingest.skip_bad_frames to drop those frames",
            frame=first,
        )
    return poses, {int(i): f"no ground-truth pose within {config.assoc_max_dt} s in {source.gt_file}" for i in uncovered}


def _no_progress(items: Iterable, total: int | None = None) -> Iterable:
    return items


def ingest_sequence(
    source: SourceSequence, config: IngestConfig, paths: IngestPaths, progress: Callable[..., Iterable] = _no_progress
) -> dict:
    """Decode ``source`` frame by frame into the outputs at ``paths``; returns the counts for the manifest
    (frames, size, source, what ground truth was written, and the skipped frames with their reasons).

    ``progress(iterable, total=...)`` wraps the frame loop (the pipeline's progress display).
    """
    timestamps = source.timestamps()
    poses, skipped = ground_truth_poses(source, timestamps, config)
    writer = None
    kept: list[int] = []
    depth_missing = 0
    for raw in progress(source.iter_frames(), total=len(source.frames)):
        if raw.position in skipped:
            continue
        problem = raw.error
        if problem is None:
            if writer is None:
                writer = FrameWriter(paths, source, raw, config.resolution, len(source.frames))
            problem = writer.size_problem(raw)
        if problem is not None:
            if not config.skip_bad_frames:
                raise problem
            skipped[raw.position] = str(problem)
            continue
        writer.write(len(kept), raw)
        depth_missing += int(source.has_depth and raw.depth is None)
        kept.append(raw.position)
    if not kept:
        first = min(skipped)
        raise InputDataError(f"no frame of {source.path} could be ingested ({len(skipped)} skipped); "
                             f"the first, source frame {first}: {skipped[first]}")
    writer.finish(len(kept))
    return _write_tables(source, paths, timestamps[kept], kept, poses, writer, depth_missing, skipped)


def _write_tables(source: SourceSequence, paths: IngestPaths, frame_times: np.ndarray, kept: list[int], poses: np.ndarray | None,
                  writer: FrameWriter, depth_missing: int, skipped: dict[int, str]) -> dict:
    """The frame index and ground-truth poses of the kept frames; returns the counts."""
    import pandas as pd

    index = {"index": np.arange(len(kept), dtype=np.int64), "timestamp": frame_times, "source_file": [source.frames[p].source_file for p in kept]}
    paths.frames_index.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(index).to_parquet(paths.frames_index, index=False)
    counts = {"frames": len(kept), "size": list(writer.rectifier.out_size), "source": source.source}
    if poses is not None:
        write_poses(paths.gt_poses, frame_times, poses[kept])
        counts["gt_poses"] = len(kept)
    if source.has_depth:
        counts["gt_depth"] = len(kept)
        counts["depth_missing"] = depth_missing
    if source.has_masks:
        counts["gt_masks"] = len(kept)
    counts["skipped"] = [
        {"position": p, "source_file": source.frames[p].source_file, "reason": reason} for p, reason in sorted(skipped.items())
    ]
    return counts
