"""Stage ``ingest``: a raw sequence -> undistorted, resized frames plus ground truth.

Writes ``frames`` (``[N, H, W, 3]`` uint8 zarr), ``frames_index`` (index, timestamp, source file)
and, when the source has them, ``gt_poses`` (camera-to-world at the frame timestamps), ``gt_depth``
(``[N, H, W]`` float32 metres) and ``gt_masks`` (``[N, H, W]`` bool). Frames are decoded and
written one at a time. The readers live in ``ggd_flow.io``; see docs/ingest.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ggd_flow.engine.stage import Stage, StepContext

if TYPE_CHECKING:
    from ggd_flow.errors import InputDataError
    from ggd_flow.io.sources import RawFrame, SourceSequence
    from ggd_flow.io.spec import SequenceSpec


def _sequence_spec(ctx: StepContext) -> "SequenceSpec":
    from ggd_flow.io.spec import SequenceSpec

    return SequenceSpec.from_entry(ctx.sequence, ctx.seq)


def source_files(ctx: StepContext) -> list[Path]:
    """Raw files that define the frames. A generated toy sequence has none: its catalog entry
    (in the fingerprint through ``reads_sequence_config``) determines it."""
    from ggd_flow.io.sources import raw_files

    spec = _sequence_spec(ctx)
    return [] if spec.source == "toy" and spec.path is None else raw_files(spec)


def generator_version(ctx: StepContext) -> str | None:
    """A generated toy sequence changes with the generator's version: re-ingest then."""
    if ctx.sequence.get("source") != "toy" or ctx.sequence.get("path"):
        return None
    from ggd_flow.toy.generator import GENERATOR_VERSION

    return GENERATOR_VERSION


def _toy_folder(ctx: StepContext, spec: "SequenceSpec") -> Path:
    """Generate the toy sequence into ``01_raw/{seq}`` unless the folder there matches its config."""
    from ggd_flow.io.toy_writer import is_current, write_toy_sequence
    from ggd_flow.toy import ToyConfig

    config = ToyConfig.from_options(spec.toy_options, where=f"catalog sequence '{ctx.seq}'")
    folder = ctx.catalog.data_dir / "01_raw" / ctx.seq
    if not is_current(folder, config):
        ctx.log.info("generating toy sequence '%s' into %s", ctx.seq, folder)
        write_toy_sequence(folder, config)
    return folder


class _ArtifactWriter:
    """The zarr outputs, created at the first good frame (its size fixes the camera's size when the
    calibration does not state it) and shrunk to the frames kept at the end."""

    def __init__(self, ctx: StepContext, source: "SourceSequence", first: "RawFrame", resolution, capacity: int):
        from ggd_flow.engine.datasets import create_zarr_array
        from ggd_flow.errors import InputDataError
        from ggd_flow.io.camera import nominal_camera
        from ggd_flow.io.images import FrameRectifier, target_size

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
        common = {"size": [height, width], "original_size": list(first_size), "intrinsics": self.rectifier.intrinsics.tolist()}
        self.frames = create_zarr_array(
            ctx.output_path("frames"),
            None,
            (capacity, height, width, 3),
            "uint8",
            {
                **common,
                "source": source.source,
                "source_path": str(source.path),
                "camera": camera.name,
                "distortion": list(camera.distortion),
                # Distorted cameras are undistorted into the largest view with data at every pixel.
                "undistortion": "cropped to the valid region (OpenCV alpha=0)" if camera.has_distortion else "none needed",
            },
        )
        self.depth = self.masks = None
        if source.has_depth:
            self.depth = create_zarr_array(ctx.output_path("gt_depth"), None, (capacity, height, width), "float32", {**common, "units": "metres", "unknown": 0.0})
        if source.has_masks:
            self.masks = create_zarr_array(ctx.output_path("gt_masks"), None, (capacity, height, width), "bool", {**common, "true_means": "independently moving"})

    def size_problem(self, raw: "RawFrame") -> "InputDataError | None":
        """An error for a frame whose size differs from the first frame's (None when it matches)."""
        from ggd_flow.errors import InputDataError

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

    def write(self, slot: int, raw: "RawFrame") -> None:
        self.frames[slot] = self.rectifier.color(raw.color)
        if self.depth is not None and raw.depth is not None:
            self.depth[slot] = self.rectifier.nearest(raw.depth)
        if self.masks is not None:
            self.masks[slot] = self.rectifier.nearest(raw.mask)

    def finish(self, count: int) -> None:
        for array in (self.frames, self.depth, self.masks):
            if array is not None:
                array.resize((count,) + tuple(array.shape[1:]))


def run(ctx: StepContext) -> dict:
    from dataclasses import replace

    import numpy as np
    import pandas as pd

    from ggd_flow.errors import InputDataError
    from ggd_flow.geometry import pose_to_tum
    from ggd_flow.io.sources import open_source
    from ggd_flow.io.spec import IngestConfig
    from ggd_flow.io.tum import interpolate_poses

    spec = _sequence_spec(ctx)
    config = IngestConfig.from_params(ctx.params.get("ingest", {}), spec)
    if spec.source == "toy" and spec.path is None:
        spec = replace(spec, path=_toy_folder(ctx, spec))
    source = open_source(spec, config.assoc_max_dt)
    timestamps = source.timestamps()
    skipped: dict[int, str] = {}

    poses = None
    if source.gt_rows is not None:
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
        skipped.update({int(i): f"no ground-truth pose within {config.assoc_max_dt} s in {source.gt_file}" for i in uncovered})

    writer = None
    kept: list[int] = []
    depth_missing = 0
    for raw in ctx.progress(source.iter_frames(), total=len(source.frames)):
        if raw.position in skipped:
            continue
        problem = raw.error
        if problem is None:
            if writer is None:
                writer = _ArtifactWriter(ctx, source, raw, config.resolution, len(source.frames))
            problem = writer.size_problem(raw)
        if problem is not None:
            if not config.skip_bad_frames:
                raise problem
            ctx.log.warning("skipping frame %d: %s", raw.position, problem)
            skipped[raw.position] = str(problem)
            continue
        writer.write(len(kept), raw)
        depth_missing += int(source.has_depth and raw.depth is None)
        kept.append(raw.position)
    if not kept:
        raise InputDataError(f"no frame of {source.path} could be ingested ({len(skipped)} skipped); see the reasons above")
    writer.finish(len(kept))

    frame_times = timestamps[kept]
    ctx.save(
        "frames_index",
        pd.DataFrame(
            {
                "index": np.arange(len(kept), dtype=np.int64),
                "timestamp": frame_times,
                "source_file": [source.frames[p].source_file for p in kept],
            }
        ),
    )
    counts = {"frames": len(kept), "size": list(writer.rectifier.out_size), "source": source.source}
    if poses is not None:
        rows = pose_to_tum(poses[kept])
        table = {"index": np.arange(len(kept), dtype=np.int64), "timestamp": frame_times}
        table.update({name: rows[:, i] for i, name in enumerate(("tx", "ty", "tz", "qx", "qy", "qz", "qw"))})
        ctx.save("gt_poses", pd.DataFrame(table))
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


STAGE = Stage(
    name="ingest",
    version="2",
    outputs=("frames", "frames_index", "gt_poses", "gt_depth", "gt_masks"),
    optional_outputs=("gt_poses", "gt_depth", "gt_masks"),
    params=("ingest",),
    source_files=source_files,
    fingerprint_extra=generator_version,
    reads_sequence_config=True,
    run=run,
    description="read a raw sequence into undistorted, resized frames plus its ground truth",
)
