"""Stage ``report``: one report over every sequence of the catalog (docs/report.md).

Writes ``08_reporting/report.html`` (open it in a browser; works offline from ``file://``),
``report.md`` (the same in Markdown), ``report_files/`` beside them (the pictures, one 3D scene per
sequence and three.js's licence) and ``summary.json`` (the tables' numbers and what ran), and
prints the paper's tables. Reads each sequence's frames, masks, trajectory and evaluation, the
map's artifacts where the map stage wrote them, the manifests (time, memory, parameters, versions) and
the ablation tables in ``report.ablation_dir``. Whatever has not run shows as "not run".
"""

from __future__ import annotations

from ggd_flow.engine.stage import InputRef, Stage, StepContext

SEQUENCE_INPUTS = ("frames", "frames_index", "masks", "mask_metrics", "trajectory", "metrics")
OPTIONAL_INPUTS = ("gt_poses", "gt_masks", "gaussians", "renders", "uncertainty")
TITLE = "GGD-SLAM run report"
LICENCE_FILE = "three.js-LICENSE.txt"


def report_inputs(ctx: StepContext) -> list[InputRef]:
    """Every sequence's artifacts, so the report runs after them and again whenever one changes."""
    refs = []
    for seq in ctx.catalog.sequences:
        refs += [InputRef(name, seq) for name in SEQUENCE_INPUTS]
        refs += [InputRef(name, seq, optional=True) for name in OPTIONAL_INPUTS]
    return refs


def ablation_files(ctx: StepContext) -> list:
    """The ablation tables enter the fingerprint: a new or changed table re-runs the report."""
    folder = ctx.catalog.data_dir / ctx.param("report.ablation_dir")
    return sorted(folder.glob("*.parquet")) if folder.is_dir() else []


def _rows(array, indices):  # array: zarr [N, ...], indices: [K] int64 -> [K, ...]
    """``array[indices]`` (frames along the first axis) as numpy, reading only those frames."""
    import numpy as np

    return np.asarray(array.oindex[indices.tolist()])


def load_sequence(ctx: StepContext, seq: str, stage_names: list[str]):
    """What the report shows of ``seq``: a few frames and what was made of them, the trajectories, the
    evaluation, a subset of the map and the manifests of ``stage_names``; None for what is absent."""
    import numpy as np

    from ggd_flow.io.poses import poses_from_columns
    from ggd_flow.mapping.ply import read_gaussian_ply
    from ggd_flow.report.data import FrameStrip, SequenceArtifacts, strip_indices
    from ggd_flow.report.viewer import sample_indices

    def present(name: str) -> bool:
        return name in ctx.catalog.datasets and ctx.has_input(name, seq)

    frames = ctx.load("frames", seq)  # [N, H, W, 3] uint8
    count, height, width = frames.shape[:3]
    indices = strip_indices(count, int(ctx.param("report.strip_frames")))
    strip = {"frames": _rows(frames, indices)}
    if present("masks"):
        masks = ctx.load("masks", seq)
        strip["masks"] = _rows(masks["mask"], indices).astype(bool)
        strip["probabilities"] = _rows(masks["prob"], indices).astype(np.float32) if "prob" in masks else None
    if present("gt_masks"):
        strip["true_masks"] = _rows(ctx.load("gt_masks", seq), indices).astype(bool)
    if present("renders"):
        renders = ctx.load("renders", seq)
        strip["renders"] = _rows(renders["rgb"], indices)
        strip["depths"] = _rows(renders["depth"], indices).astype(np.float32) if "depth" in renders else None
    if present("uncertainty"):
        strip["uncertainty"] = _rows(ctx.load("uncertainty", seq)["uncertainty"], indices).astype(np.float32)
    artifacts = SequenceArtifacts(seq, count, (height, width), str(ctx.catalog.sequences[seq].get("source", "")),
                                  FrameStrip(indices, **strip))
    if present("trajectory"):
        artifacts.estimate = ctx.load("trajectory", seq)
    if present("gt_poses"):
        artifacts.reference = poses_from_columns(ctx.load("gt_poses", seq), where=str(ctx.input_path("gt_poses", seq)))
    if present("metrics"):
        artifacts.evaluation = ctx.load("metrics", seq).iloc[0].to_dict()
    if present("mask_metrics"):
        artifacts.mask_scores = ctx.load("mask_metrics", seq)
    if present("gaussians"):
        gaussians = read_gaussian_ply(ctx.input_path("gaussians", seq))
        keep = sample_indices(len(gaussians["means"]), int(ctx.param("report.viewer_points")))
        artifacts.map_points, artifacts.map_colours = gaussians["means"][keep], gaussians["colors_rgb"][keep]
        artifacts.map_total = len(gaussians["means"])
    artifacts.manifests = {name: m for name in stage_names if (m := ctx.manifest(name, seq)) is not None}
    return artifacts


def load_ablations(ctx: StepContext) -> dict:
    import pandas as pd

    return {path.stem.replace("_", " "): pd.read_parquet(path) for path in ablation_files(ctx)}


def run(ctx: StepContext) -> dict:
    import os
    import time

    from ggd_flow.errors import CatalogError
    from ggd_flow.report.build import build_report
    from ggd_flow.report.data import RunArtifacts
    from ggd_flow.report.html import render_html
    from ggd_flow.report.markdown import render_markdown
    from ggd_flow.report.viewer import three_licence
    from stages import load_stages

    page = ctx.catalog.dataset("report_html", None).filepath
    if ctx.catalog.dataset("report_md", None).filepath.parent != page.parent:
        raise CatalogError("datasets report_html and report_md must lie in the same folder (their pictures are linked relative to it)")
    files_link = os.path.relpath(ctx.catalog.dataset("report_files", None).filepath, page.parent).replace(os.sep, "/")
    stages = [stage for stage in load_stages().values() if stage.name != ctx.stage.name]
    per_sequence = [stage.name for stage in stages if stage.per_sequence]
    global_manifests = {stage.name: m for stage in stages if not stage.per_sequence and (m := ctx.manifest(stage.name, None))}
    sequences = [load_sequence(ctx, seq, per_sequence) for seq in ctx.progress(list(ctx.catalog.sequences), desc="sequences")]
    artifacts = RunArtifacts(
        sequences, [stage.name for stage in stages if not stage.on_demand or stage.name in global_manifests], global_manifests,
        load_ablations(ctx), str(ctx.catalog.data_dir), ctx.param("evaluate.align"), float(ctx.param("evaluate.max_time_difference")),
        time.strftime("%Y-%m-%d %H:%M"),
    )
    report = build_report(artifacts, files_link, f"{files_link}/{LICENCE_FILE}")
    files = ctx.output_path("report_files")
    files.mkdir(parents=True, exist_ok=True)
    for name, png in report.images.items():
        (files / name).write_bytes(png)
    for name, script in report.scenes.items():
        (files / name).write_text(script, encoding="utf-8")
    (files / LICENCE_FILE).write_text(three_licence(), encoding="utf-8")
    ctx.save("report_html", render_html(TITLE, report.blocks))
    ctx.save("report_md", render_markdown(TITLE, report.blocks))
    ctx.save("report", report.summary)
    # The run's headline numbers where the user is looking; the page has the rest.
    print(f"\n{report.terminal}\n\nreport: {page}\n", flush=True)
    return {"sequences": len(sequences), "pictures": len(report.images), "scenes": len(report.scenes)}


STAGE = Stage(
    name="report",
    version="1",
    per_sequence=False,
    extra_inputs=report_inputs,
    source_files=ablation_files,
    outputs=("report_html", "report_md", "report_files", "report"),
    params=("report", "evaluate.align", "evaluate.max_time_difference"),
    run=run,
    description="the run report: the paper's tables, pictures per sequence, a 3D view, time, memory and parameters",
)
