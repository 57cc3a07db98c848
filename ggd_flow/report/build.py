"""The report's content: from :class:`~ggd_flow.report.data.RunArtifacts` to format-neutral blocks,
the pictures they show, the 3D scenes and a JSON summary. No file or catalog access: the report
stage loads the artifacts and writes what this returns.

Order of the page: a summary a reader takes in at a glance, the paper's tables, the 3D view, one
section per sequence, then how the run was made (time, memory, parameters, versions).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ggd_flow.errors import InputDataError
from ggd_flow.metrics.masks import summarise_frames
from ggd_flow.metrics.trajectory import evaluate_trajectory
from ggd_flow.report import plots
from ggd_flow.report.data import RunArtifacts, SequenceArtifacts
from ggd_flow.report.document import Block, Bullets, Code, GroupedTable, Heading, Image, Paragraph, Table, Viewer
from ggd_flow.report.tables import (
    MASK_TABLE, NOT_RUN, RESOURCE_TABLE, TABLE_I, TABLE_II, Metric, PaperTable, cell_text, is_empty, paper_table,
    table_text,
)
from ggd_flow.report.viewer import scene_payload, scene_script

ABLATION_LABELS = {
    "ate_rmse_cm": "ATE [cm]", "ate_std_cm": "Std [cm]", "psnr_static_db": "PSNR↑", "ssim_static": "SSIM↑",
    "lpips_static": "LPIPS↓", "J_mean": "J↑", "F_mean": "F↑", "fps": "frames/s", "psnr_static_db_sd": "PSNR sd",
}
"""Header labels of known ablation columns; others are shown by their column name."""
ABLATION_KEYS = ("variant", "seq")
TITLE_I = "Table I: tracking, ATE RMSE and Std (cm, Sim(3)-aligned)"
TITLE_II = "Table II: rendering on static regions (PSNR dB, SSIM, LPIPS)"
TITLE_MASKS = "Motion masks: DAVIS J and F against ground-truth masks"
SUMMARY_KEYS = ("table_I", "table_II", "masks")
"""Keys of the main tables in summary.json, in the order of :func:`main_tables`."""


@dataclass
class Report:
    blocks: list[Block]
    images: dict[str, bytes] = field(default_factory=dict)
    """File name inside the files folder -> PNG."""
    scenes: dict[str, str] = field(default_factory=dict)
    """File name inside the files folder -> classic script of one 3D scene."""
    summary: dict = field(default_factory=dict)
    """The tables' numbers and what ran, JSON-able."""
    terminal: str = ""
    """The main tables as fixed-width text."""


@dataclass
class TrajectoryComparison:
    """The estimate Sim(3)/SE(3)-aligned onto the ground truth, on the matched poses."""

    times: np.ndarray  # [K] float64 estimate timestamps
    estimate: np.ndarray  # [K, 3] aligned estimated camera centres
    reference: np.ndarray  # [K, 3] ground-truth camera centres
    errors_cm: np.ndarray  # [K] float64
    rmse_cm: float
    scale: float
    rotation: np.ndarray  # [3, 3]
    translation: np.ndarray  # [3]

    def apply(self, points: np.ndarray) -> np.ndarray:  # points: [P, 3] in the estimate's frame -> [P, 3]
        """The alignment applied to other points of the estimate's frame (the whole path, the map)."""
        return _aligned(points, self.scale, self.rotation, self.translation)


def _aligned(points: np.ndarray, scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    return scale * np.asarray(points, np.float64) @ np.asarray(rotation).T + np.asarray(translation)


def compare_trajectories(seq: SequenceArtifacts, align: str, max_time_difference: float) -> tuple[TrajectoryComparison | None, str]:
    """The aligned comparison, or None and why there is none."""
    if seq.estimate is None:
        return None, "tracking has not run"
    if seq.reference is None:
        return None, "no ground-truth trajectory"
    try:
        ate = evaluate_trajectory(seq.reference, seq.estimate, align, max_time_difference,
                                  reference_name="the ground truth", estimate_name="the tracked trajectory")
    except InputDataError as exc:
        return None, str(exc)
    est_times, est_poses = seq.estimate
    matched = np.asarray(est_poses, np.float64)[ate["estimate_indices"], :3, 3]
    return TrajectoryComparison(
        times=np.asarray(est_times, np.float64)[ate["estimate_indices"]],
        estimate=_aligned(matched, ate["scale"], ate["rotation"], ate["translation"]),
        reference=np.asarray(seq.reference[1], np.float64)[ate["reference_indices"], :3, 3],
        errors_cm=100.0 * ate["errors"], rmse_cm=100.0 * ate["rmse"], scale=ate["scale"],
        rotation=ate["rotation"], translation=ate["translation"],
    ), ""


def file_stems(names: list[str]) -> dict[str, str]:
    """A safe, unique file-name stem per sequence name: ``00_toy_walker``."""
    return {name: f"{index:02d}_{re.sub(r'[^A-Za-z0-9_.-]', '_', name)}" for index, name in enumerate(names)}


def anchor(name: str) -> str:
    return "seq-" + re.sub(r"[^A-Za-z0-9_-]", "-", name)


def evaluation_results(run: RunArtifacts) -> pd.DataFrame:
    """One row per evaluated sequence: the evaluate stage's columns plus the mask scores; a column
    another sequence has and this one lacks holds NOT_RUN (its stage did not write it here)."""
    rows = []
    for seq in run.sequences:
        row = dict(seq.evaluation or {})
        row["seq"] = seq.name
        if seq.mask_scores is not None:
            summary = summarise_frames(seq.mask_scores)
            row.update(J_mean=summary["J_mean"], F_mean=summary["F_mean"])
        if seq.evaluation is not None or seq.mask_scores is not None:
            rows.append(row)
    frame = pd.DataFrame(rows)
    for index, row in enumerate(rows):
        for column in set(frame.columns) - set(row):
            frame[column] = frame[column].astype(object)
            frame.at[index, column] = NOT_RUN
    return frame


def main_tables(run: RunArtifacts) -> list[PaperTable]:
    """Table I, Table II and the mask table."""
    results = evaluation_results(run)
    names = [seq.name for seq in run.sequences]
    sources = sorted({str(s.evaluation["render_mask_source"]) for s in run.sequences
                      if s.evaluation and isinstance(s.evaluation.get("render_mask_source"), str)})
    source_note = {"gt": "ground-truth masks", "gmm": "the predicted masks"}
    caption_ii = ("Static regions: " + " / ".join(source_note.get(s, s) for s in sources) + ".") if sources else ""
    return [
        paper_table(results, TABLE_I, names, title=TITLE_I,
                    caption=f"Alignment {run.align}, poses matched within {run.max_time_difference} s (as evo does)."),
        paper_table(results, TABLE_II, names, title=TITLE_II, caption=caption_ii),
        paper_table(results, MASK_TABLE, names, title=TITLE_MASKS,
                    caption="n/a: no ground-truth masks." if results.get("J_mean", pd.Series(dtype=float)).isna().any() else ""),
    ]


def ablation_tables(run: RunArtifacts) -> list[PaperTable]:
    """Each ablation table in the paper's layout, variants as rows."""
    tables = []
    for title, frame in run.ablations.items():
        missing = [key for key in ABLATION_KEYS if key not in frame.columns]
        if missing:
            raise InputDataError(f"ablation table '{title}' has no column {missing} (it needs 'variant', 'seq' and metric columns)")
        metrics = tuple(Metric(column, ABLATION_LABELS.get(column, column), 3 if frame[column].abs().max() < 1 else 2)
                        for column in frame.columns if column not in ABLATION_KEYS and pd.api.types.is_numeric_dtype(frame[column]))
        sequences = list(dict.fromkeys(frame["seq"].astype(str)))
        tables.append(paper_table(frame.assign(seq=frame["seq"].astype(str)), metrics, sequences, title=title, row_column="variant"))
    return tables


def table_summary(table: PaperTable) -> dict:
    """``{row: {group: {metric: value}}}`` with NaN as None."""
    out: dict = {}
    for label in table.cells.index:
        for group in table.groups:
            for metric in table.metrics:
                value = table.cells.loc[label, (group, metric.column)]
                out.setdefault(str(label), {}).setdefault(group, {})[metric.column] = (
                    value if isinstance(value, str) else (value if math.isfinite(value) else None))
    return out


def _mean_text(table: PaperTable, column: str, unit: str = "", decimals: int = 2) -> str:
    value = table.cells.iloc[0][(table.groups[-1], column)]
    return cell_text(value, decimals) + (unit if not isinstance(value, str) and math.isfinite(value) else "")


def summary_blocks(run: RunArtifacts, tables: list[PaperTable], not_run: list[str]) -> list[Block]:
    table_i, table_ii, table_masks = tables
    names = [seq.name for seq in run.sequences]
    items = []
    if is_empty(table_i):
        items.append("**Tracking**: not run.")
    else:
        ate = {n: table_i.cells.iloc[0][(n, "ate_rmse_cm")] for n in names}
        known = {n: v for n, v in ate.items() if not isinstance(v, str) and math.isfinite(v)}
        extremes = f" (best {min(known, key=known.get)}, worst {max(known, key=known.get)})" if len(known) > 1 else ""
        items.append(f"**Tracking**: mean ATE RMSE **{_mean_text(table_i, 'ate_rmse_cm', ' cm')}** over the "
                     f"{len(known)} sequence(s) with ground truth{extremes}." if known else
                     "**Tracking**: ran; no sequence has a ground-truth trajectory to score it against.")
    items.append("**Motion masks**: not run." if is_empty(table_masks) else
                 f"**Motion masks**: mean J **{_mean_text(table_masks, 'J_mean', '', 3)}**, "
                 f"F {_mean_text(table_masks, 'F_mean', '', 3)} (sequences with ground-truth masks).")
    items.append("**Map**: not run (Table II and the render pictures come with the map stage)." if is_empty(table_ii) else
                 f"**Map**: mean PSNR **{_mean_text(table_ii, 'psnr_static_db', ' dB')}**, SSIM "
                 f"{_mean_text(table_ii, 'ssim_static', '', 3)}, LPIPS {_mean_text(table_ii, 'lpips_static', '', 3)} on static regions.")
    manifests = [m for seq in run.sequences for m in seq.manifests.values()] + list(run.global_manifests.values())
    if manifests:
        wall = sum(float(m.get("wall_s", 0.0)) for m in manifests)
        peak = max(manifests, key=lambda m: float(m.get("peak_rss_mb", 0.0)))
        items.append(f"**Cost**: {_duration(wall)} of stage time over {len(manifests)} steps; largest peak memory "
                     f"{float(peak.get('peak_rss_mb', 0.0)):.0f} MiB ({peak.get('stage')}).")
    items.append("**Stages without results**: " + ", ".join(not_run) + "." if not_run else "**Every stage ran.**")
    intro = (f"{len(names)} sequence(s) from `{run.data_dir}`" + (f", report made {run.created}" if run.created else "")
             + ". Cells say *not run* where a stage has not produced the number and *n/a* where the data has none "
             "(e.g. no ground truth).")
    return [Heading(2, "Summary", "summary"), Paragraph(intro), Bullets(tuple(items)), overview_table(run)]


def _duration(seconds: float) -> str:
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest} s" if minutes else f"{seconds:.1f} s"


def overview_table(run: RunArtifacts) -> Table:
    """One line per sequence with its headline numbers and a link to its section."""
    rows = []
    for seq in run.sequences:
        row = seq.evaluation or {}

        def number(column: str, decimals: int) -> str:
            return cell_text(float(row[column]), decimals) if column in row and row[column] is not None else NOT_RUN

        masks = summarise_frames(seq.mask_scores) if seq.mask_scores is not None else None
        rows.append((
            f"[{seq.name}](#{anchor(seq.name)})", str(seq.frame_count), f"{seq.size[0]}x{seq.size[1]}",
            number("ate_rmse_cm", 2), number("ate_rmse_percent_of_path", 2), number("scale", 3),
            cell_text(masks["J_mean"], 3) if masks else NOT_RUN, number("psnr_static_db", 2),
            str(row.get("note", "")) if seq.evaluation else "evaluate not run",
        ))
    return Table(("sequence", "frames", "size", "ATE RMSE [cm]", "% of path", "Sim(3) scale", "J", "PSNR [dB]", "note"),
                 tuple(rows), "Per sequence at a glance; the names link to each sequence's section.")


class _Pictures:
    """Collects the report's pictures and scenes under ``files_dir`` and returns the blocks showing them."""

    def __init__(self, files_dir: str):
        self.files_dir = files_dir
        self.images: dict[str, bytes] = {}
        self.scenes: dict[str, str] = {}

    def image(self, name: str, png: bytes, alt: str, caption: str) -> Image:
        self.images[name] = png
        return Image(f"{self.files_dir}/{name}", alt, caption)

    def scene(self, name: str, payload: dict) -> str:
        self.scenes[name] = scene_script(payload)
        return f"{self.files_dir}/{name}"


def sequence_blocks(seq: SequenceArtifacts, stem: str, run: RunArtifacts, pictures: _Pictures) -> tuple[list[Block], dict | None]:
    """The section of one sequence, and its 3D scene (None without a trajectory)."""
    blocks: list[Block] = [Heading(2, f"Sequence {seq.name}", anchor(seq.name)),
                           Paragraph(f"{seq.frame_count} frames of {seq.size[0]}x{seq.size[1]} pixels" +
                                     (f", source {seq.source}" if seq.source else "") + ".")]
    comparison, why = compare_trajectories(seq, run.align, run.max_time_difference)
    blocks.append(Heading(3, "Trajectory"))
    scene = None
    if comparison is not None:
        blocks.append(pictures.image(
            f"{stem}_trajectory.png",
            plots.trajectory_figure(comparison.times, comparison.estimate, comparison.reference, seq.name),
            f"trajectory of {seq.name}",
            f"Estimate ({run.align}-aligned, scale {comparison.scale:.3f}) against ground truth: top view and each axis over time."))
        blocks.append(pictures.image(
            f"{stem}_ate.png", plots.ate_figure(comparison.times, comparison.errors_cm, comparison.rmse_cm),
            f"ATE along time of {seq.name}", "Position error of each matched pose after alignment."))
        scene = scene_payload(seq.name, comparison.apply(seq.estimate[1][:, :3, 3]), seq.reference[1][:, :3, 3],
                              comparison.apply(seq.map_points) if seq.map_points is not None else None, seq.map_colours)
    elif seq.estimate is not None:
        times, poses = seq.estimate
        blocks.append(Paragraph(f"No comparison with ground truth: {why}. The estimate in the tracker's frame:"))
        blocks.append(pictures.image(f"{stem}_trajectory.png", plots.trajectory_figure(times, poses[:, :3, 3], None, seq.name),
                                     f"trajectory of {seq.name}", "Estimated camera path (the first camera's frame, arbitrary scale)."))
        scene = scene_payload(seq.name, poses[:, :3, 3], None, seq.map_points, seq.map_colours)
    else:
        blocks.append(Paragraph("Tracking: not run."))
    blocks += strip_blocks(seq, stem, pictures)
    return blocks, scene


def strip_blocks(seq: SequenceArtifacts, stem: str, pictures: _Pictures) -> list[Block]:
    """Masks, renders and uncertainty on a few frames."""
    strip = seq.strip
    blocks: list[Block] = [Heading(3, "Motion masks")]
    if strip is None:
        return blocks + [Paragraph("Frames: not ingested.")]
    titles = [f"frame {int(i)}" for i in strip.indices]
    if strip.masks is None:
        blocks.append(Paragraph("Masks: not run."))
    else:
        rows = [plots.GridRow("predicted", plots.mask_overlay(strip.frames, strip.masks, plots.PREDICTED_MASK_RGB))]
        if strip.probabilities is not None:
            rows.append(plots.GridRow("probability", strip.probabilities, "magma", 0.0, 1.0, "P(moving)"))
        if strip.true_masks is not None:
            rows.append(plots.GridRow("ground truth", plots.mask_overlay(strip.frames, strip.true_masks, plots.TRUE_MASK_RGB)))
        blocks.append(pictures.image(f"{stem}_masks.png", plots.image_grid(rows, titles), f"motion masks of {seq.name}",
                                     "Predicted dynamic pixels in red" + (", ground truth in green." if strip.true_masks is not None else
                                                                          "; the sequence has no ground-truth masks.")))
    blocks.append(Heading(3, "Renders"))
    if strip.renders is None:
        blocks.append(Paragraph("Renders: not run (map stage)."))
    else:
        dynamic = strip.true_masks if strip.true_masks is not None else strip.masks
        error = np.abs(strip.frames.astype(np.float32) - strip.renders.astype(np.float32)).mean(axis=-1)
        if dynamic is not None:
            error[dynamic] = np.nan
        rows = [plots.GridRow("input", strip.frames), plots.GridRow("render", strip.renders),
                plots.GridRow("|error|, static", error, "viridis", 0.0, 64.0, "mean abs. error (0-255)")]
        if strip.depths is not None:
            # Pixels the map does not cover render far away: the upper bound ignores them.
            depth_range = plots.colour_range(strip.depths[strip.depths > 0], 95.0)
            rows.append(plots.GridRow("depth", strip.depths, "turbo", *depth_range, "rendered depth"))
        blocks.append(pictures.image(f"{stem}_renders.png", plots.image_grid(rows, titles), f"renders of {seq.name}",
                                     "The map rendered from the tracked pose next to the input; the error row greys out "
                                     "dynamic pixels (" + ("ground-truth" if strip.true_masks is not None else "predicted") + " masks)."))
    blocks.append(Heading(3, "Uncertainty"))
    if strip.uncertainty is None:
        blocks.append(Paragraph("Uncertainty: not run (map stage)."))
    else:
        rows = [plots.GridRow("input", strip.frames),
                plots.GridRow("uncertainty", strip.uncertainty, "inferno", *plots.colour_range(strip.uncertainty), "uncertainty U")]
        blocks.append(pictures.image(f"{stem}_uncertainty.png", plots.image_grid(rows, titles), f"uncertainty of {seq.name}",
                                     "The mapping's per-pixel uncertainty U (bright: high, such pixels weigh less in the map's loss)."))
    return blocks


def run_details_blocks(run: RunArtifacts) -> list[Block]:
    """Wall time and peak memory per step, and the parameters and versions that made the run."""
    names = [seq.name for seq in run.sequences]
    records = [{"stage": stage, "seq": seq.name, "wall_s": m.get("wall_s"), "peak_rss_mb": m.get("peak_rss_mb")}
               for stage in run.stages for seq in run.sequences if (m := seq.manifests.get(stage))]
    blocks: list[Block] = [Heading(2, "How the run was made", "run")]
    if records:
        blocks.append(GroupedTable(paper_table(pd.DataFrame(records), RESOURCE_TABLE, names, title="Time and memory per step",
                                               caption="Peak resident memory is of the whole process.",
                                               row_column="stage", aggregate_label="all (sum / max)")))
    for stage, manifest in run.global_manifests.items():
        blocks.append(Paragraph(f"Global step {stage}: {float(manifest.get('wall_s', 0)):.1f} s, "
                                f"peak {float(manifest.get('peak_rss_mb', 0)):.0f} MiB."))
    by_stage = {stage: {seq.name: seq.manifests[stage] for seq in run.sequences if stage in seq.manifests} for stage in run.stages}
    by_stage.update({stage: {"(all sequences)": manifest} for stage, manifest in run.global_manifests.items()})
    rows, codes, libraries, versions = [], [], {}, set()
    for stage, manifests in by_stage.items():
        if not manifests:
            continue
        components = {seq: m.get("components", {}) for seq, m in manifests.items()}
        code = sorted({str(c.get("version", "?")) for c in components.values()})
        params = {seq: c.get("params", {}) for seq, c in components.items()}
        same = len({json.dumps(p, sort_keys=True) for p in params.values()}) == 1
        rows.append((stage, "/".join(code), str(len(manifests)), "same for all" if same else "differ per sequence",
                     min(str(m.get("started", "")) for m in manifests.values())))
        shown = next(iter(params.values())) if same else params
        codes.append(Code(json.dumps(shown, indent=2, sort_keys=True, default=str), f"parameters of {stage}"))
        for m in manifests.values():
            versions.add(str(m.get("ggd_flow", "?")))
            for library, version in (m.get("libraries") or {}).items():
                libraries.setdefault(library, set()).add(str(version))
    if rows:
        blocks.append(Table(("stage", "code version", "steps", "parameters", "first started"), tuple(rows),
                            "Code version: the stage's own version (bumped when its outputs change); ggd-flow "
                            + ", ".join(sorted(versions)) + "."))
        blocks.append(Table(("library", "version"), tuple((k, ", ".join(sorted(v))) for k, v in sorted(libraries.items())),
                            "Library versions recorded in the manifests."))
        blocks.append(Paragraph("The exact parameters of each stage (from its manifests; `ggd-flow params` prints the "
                                "effective ones of a catalog):"))
        blocks += codes
    else:
        blocks.append(Paragraph("No manifests: nothing has run in this data directory."))
    return blocks


def build_report(run: RunArtifacts, files_dir: str = "report_files", licence_path: str = "") -> Report:
    """The whole report; picture and scene paths in blocks are ``{files_dir}/{name}``."""
    pictures = _Pictures(files_dir)
    tables = main_tables(run)
    ablations = ablation_tables(run)
    has_results = lambda stage: any(stage in s.manifests for s in run.sequences) or stage in run.global_manifests  # noqa: E731
    not_run = [stage for stage in run.stages if not has_results(stage)]
    stems = file_stems([seq.name for seq in run.sequences])
    sections: list[Block] = []
    scenes = {}
    for seq in run.sequences:
        blocks, scene = sequence_blocks(seq, stems[seq.name], run, pictures)
        sections += blocks
        if scene is not None:
            scenes[seq.name] = pictures.scene(f"{stems[seq.name]}_scene.js", scene)
    blocks: list[Block] = summary_blocks(run, tables, not_run)
    blocks += [Heading(2, "Tables", "tables")] + [GroupedTable(table) for table in tables]
    blocks += [Heading(3, "Ablations")] + ([GroupedTable(t) for t in ablations] or [
        Paragraph("No ablation tables in this data directory (see docs/report.md for how they get there).")])
    blocks.append(Heading(2, "3D view", "view"))
    blocks.append(Viewer(scenes, licence_path) if scenes else Paragraph("3D view: no trajectory yet (tracking not run)."))
    blocks += sections
    blocks += run_details_blocks(run)
    summary = {
        "sequences": [seq.name for seq in run.sequences], "not_run": not_run, "created": run.created,
        "tables": dict(zip(SUMMARY_KEYS, map(table_summary, tables))),
        "ablations": {table.title: table_summary(table) for table in ablations},
    }
    terminal = "\n\n".join(table_text(table) for table in tables)
    summary["terminal"] = terminal
    return Report(blocks, pictures.images, pictures.scenes, summary, terminal)
