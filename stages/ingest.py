"""Stage ``ingest``: a raw sequence -> undistorted, resized frames plus ground truth.

Writes ``frames`` (``[N, H, W, 3]`` uint8 zarr), ``frames_index`` (index, timestamp, source file)
and, when the source has them, ``gt_poses`` (camera-to-world at the frame timestamps), ``gt_depth``
(``[N, H, W]`` float32 metres) and ``gt_masks`` (``[N, H, W]`` bool). Frames are decoded and
written one at a time by :func:`ggd_flow.io.ingest.ingest_sequence`; the readers live in
``ggd_flow.io``; see docs/ingest.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ggd_flow.engine.stage import Stage, StepContext

if TYPE_CHECKING:
    from ggd_flow.io.spec import SequenceSpec


def _sequence_spec(ctx: StepContext) -> "SequenceSpec":
    from ggd_flow.io.spec import SequenceSpec

    return SequenceSpec.from_entry(ctx.sequence, ctx.seq)


def _generated(spec: "SequenceSpec") -> bool:
    """A toy sequence without ``path`` is generated into the data directory."""
    return spec.source == "toy" and spec.path is None


def source_files(ctx: StepContext) -> list[Path]:
    """Raw files that define the frames. A generated toy sequence has none: its catalog entry
    (in the fingerprint through ``reads_sequence_config``) determines it."""
    from ggd_flow.io.sources import raw_files

    spec = _sequence_spec(ctx)
    return [] if _generated(spec) else raw_files(spec)


def generator_version(ctx: StepContext) -> str | None:
    """A generated toy sequence changes with the generator's version: re-ingest then."""
    if ctx.sequence.get("source") != "toy" or ctx.sequence.get("path"):
        return None
    from ggd_flow.toy.generator import GENERATOR_VERSION

    return GENERATOR_VERSION


def run(ctx: StepContext) -> dict:
    from dataclasses import replace

    from ggd_flow.io.ingest import IngestPaths, ingest_sequence
    from ggd_flow.io.sources import open_source
    from ggd_flow.io.spec import IngestConfig
    from ggd_flow.io.toy_writer import ensure_toy_sequence
    from ggd_flow.toy import ToyConfig

    spec = _sequence_spec(ctx)
    config = IngestConfig.from_params(ctx.params.get("ingest", {}), spec)
    if _generated(spec):
        toy = ToyConfig.from_options(spec.toy_options, where=f"catalog sequence '{ctx.seq}'")
        spec = replace(spec, path=ensure_toy_sequence(ctx.catalog.data_dir / "01_raw" / ctx.seq, toy))
    paths = IngestPaths(**{name: ctx.output_path(name) for name in STAGE.outputs})
    return ingest_sequence(open_source(spec, config.assoc_max_dt), config, paths, progress=ctx.progress)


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
