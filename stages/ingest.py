"""Stage ``ingest``: a raw sequence -> undistorted, resized frames plus ground truth.

Writes ``frames`` (``[N, H, W, 3]`` uint8 zarr), ``frames_index`` (index, timestamp, source file)
and, when the source has them, ``gt_poses`` (camera-to-world at the frame timestamps), ``gt_depth``
(``[N, H, W]`` float32 metres) and ``gt_masks`` (``[N, H, W]`` bool). Frames are decoded and
written one at a time by :func:`ggd_flow.io.ingest.ingest_sequence`; the readers live in
``ggd_flow.io``; see docs/ingest.md. Before a plan runs, :func:`check_inputs` makes sure the source
is there; after the step, the terminal hears which frames were skipped, what looks wrong in the frame
list and what was assumed for ``camera: auto``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ggd_flow.engine.stage import Stage, StepContext

if TYPE_CHECKING:
    from ggd_flow.io.spec import SequenceSpec


SKIPPED_SHOWN = 10
"""Skipped frames named on the terminal (the manifest lists every one)."""


def _sequence_spec(ctx: StepContext) -> "SequenceSpec":
    """The entry's spec; a pasted DAVIS composite without ``path`` gets the root of the catalog's
    ``davis_<sequence>`` entry (None when there is none: :func:`check_inputs` says so)."""
    from dataclasses import replace

    from ggd_flow.io.spec import SequenceSpec, davis_root

    spec = SequenceSpec.from_entry(ctx.sequence, ctx.seq)
    if spec.source == "davis" and spec.path is None:
        root = davis_root(ctx.sequence, ctx.catalog.sequences)
        spec = replace(spec, path=Path(root) if root else None)
    return spec


def _generated(spec: "SequenceSpec") -> bool:
    """A toy sequence without ``path`` is generated into the data directory."""
    return spec.source == "toy" and spec.path is None


def source_files(ctx: StepContext) -> list[Path]:
    """Raw files that define the frames. A generated toy sequence has none: its catalog entry
    (in the fingerprint through ``reads_sequence_config``) determines it. A pasted DAVIS composite
    has the files of its background and object sequences."""
    from dataclasses import replace

    from ggd_flow.io.sources import raw_files
    from ggd_flow.io.spec import pasted_sequences

    spec = _sequence_spec(ctx)
    if _generated(spec):
        return []
    parts = [replace(spec, sequence=name) for name in pasted_sequences(ctx.sequence)] or [spec]
    return sorted({f for part in parts for f in raw_files(part)})


def generator_version(ctx: StepContext) -> str | None:
    """A generated toy sequence or pasted composite changes with its generator's version: re-ingest then."""
    from ggd_flow.io.spec import pasted_sequences

    if pasted_sequences(ctx.sequence):
        from ggd_flow.io.composite import GENERATOR_VERSION as COMPOSITE_VERSION

        return f"composite {COMPOSITE_VERSION}"
    if ctx.sequence.get("source") != "toy" or ctx.sequence.get("path"):
        return None
    from ggd_flow.toy.generator import GENERATOR_VERSION

    return GENERATOR_VERSION


def check_inputs(ctx: StepContext) -> list[str]:
    """What would stop the step, seen before the plan runs: a source path or camera file that does not
    exist, a generated toy's bad options. Each message names the catalog file of the sequence."""
    from ggd_flow.errors import CatalogError
    from ggd_flow.io.camera import camera_file_problem, is_camera_name
    from ggd_flow.toy import ToyConfig

    spec = _sequence_spec(ctx)
    problems = []
    if _generated(spec):
        try:
            ToyConfig.from_options(spec.toy_options, where=f"catalog sequence '{ctx.seq}'")
        except CatalogError as exc:
            problems.append(str(exc))
    elif spec.path is None:
        problems.append(f"sequence '{ctx.seq}' pastes onto DAVIS '{spec.sequence}' but has no 'path:' and the catalog has "
                        f"no 'davis_{spec.sequence}' entry to take the DAVIS root from; give 'path:' (the DAVIS root)")
    elif not (spec.path.is_file() if spec.source == "video" else spec.path.is_dir()):
        kind = "video file" if spec.source == "video" else "folder"
        problems.append(f"path {spec.path} is not an existing {kind}; fix 'path:' of sequence '{ctx.seq}'")
    if spec.camera is not None and not is_camera_name(spec.camera):
        problems.append(camera_file_problem(spec.camera, ctx.seq))
    return [f"{ctx.sequence_file}: {problem}" for problem in problems if problem]


def run(ctx: StepContext) -> dict:
    from dataclasses import replace

    import zarr

    from ggd_flow.io.camera import AUTO_CAMERA, auto_camera_note
    from ggd_flow.io.ingest import IngestPaths, ingest_sequence
    from ggd_flow.io.sources import open_source
    from ggd_flow.io.spec import IngestConfig
    from ggd_flow.io.toy_writer import ensure_toy_sequence, toy_folder
    from ggd_flow.io.tum import frame_list_warnings
    from ggd_flow.toy import ToyConfig

    spec = _sequence_spec(ctx)
    config = IngestConfig.from_params(ctx.params.get("ingest", {}), spec)
    if _generated(spec):
        toy = ToyConfig.from_options(spec.toy_options, where=f"catalog sequence '{ctx.seq}'")
        from ggd_flow.engine.parallel import threads_per_worker

        workers = ctx.threads or threads_per_worker(1)  # the worker's share of the cores; one process: all of them
        spec = replace(spec, path=ensure_toy_sequence(toy_folder(ctx.catalog.data_dir, ctx.seq), toy, workers))
    elif spec.paste is not None:
        # Objects pasted onto a DAVIS sequence: a DAVIS root of its own in the data directory, written anew
        # whenever the step runs (a few seconds), so a changed source file never leaves an old composite.
        from ggd_flow.io.composite import paste_config, write_davis_composite

        folder = write_davis_composite(toy_folder(ctx.catalog.data_dir, ctx.seq), spec.path, spec.sequence,
                                       paste_config(spec.paste, f"catalog sequence '{ctx.seq}'"))
        spec = replace(spec, path=folder, sequence=folder.name)
    paths = IngestPaths(**{name: ctx.output_path(name) for name in STAGE.outputs})
    source = open_source(spec, config.assoc_max_dt)
    for message in frame_list_warnings(source.path, [frame.source_file for frame in source.frames], source.timestamps()):
        ctx.warn(message)
    counts = ingest_sequence(source, config, paths, progress=ctx.progress)
    skipped = counts["skipped"]
    for frame in skipped[:SKIPPED_SHOWN]:
        ctx.warn(f"skipped source frame {frame['position']} (ingest.skip_bad_frames): {frame['reason']}")
    if len(skipped) > SKIPPED_SHOWN:
        ctx.warn(f"and {len(skipped) - SKIPPED_SHOWN} more skipped frames; the manifest's counts.skipped lists them all")
    if spec.camera == AUTO_CAMERA:
        ctx.warn(auto_camera_note(*zarr.open(str(paths.frames), mode="r").attrs["original_size"]))
    return counts


STAGE = Stage(
    name="ingest",
    version="2",
    outputs=("frames", "frames_index", "gt_poses", "gt_depth", "gt_masks"),
    optional_outputs=("gt_poses", "gt_depth", "gt_masks"),
    params=("ingest",),
    source_files=source_files,
    check_inputs=check_inputs,
    fingerprint_extra=generator_version,
    reads_sequence_config=True,
    run=run,
    description="read a raw sequence into undistorted, resized frames plus its ground truth",
)
