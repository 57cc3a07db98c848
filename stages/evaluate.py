"""Stage ``evaluate``: absolute trajectory error of the tracked camera path, one row per sequence.

Writes ``07_eval/{seq}.parquet`` with the columns of ``COLUMNS``. The estimate (``trajectory``) is
matched to ``gt_poses`` by timestamp within ``evaluate.max_time_difference`` seconds and aligned
with ``evaluate.align`` (see ggd_flow.metrics.trajectory, which computes every number as evo
does). ``path_length_m`` is that of the whole ground-truth path. Without ground truth the ATE
columns are NaN and ``note`` says 'no ground truth'. ``track_wall_s`` and ``track_peak_rss_mb`` come
from the track step's manifest.
"""

from __future__ import annotations

from ggd_flow.engine.stage import Stage, StepContext

COLUMNS = (
    "seq", "align", "ate_rmse_cm", "ate_std_cm", "ate_mean_cm", "ate_median_cm", "ate_max_cm", "pairs", "scale",
    "frames", "keyframes", "path_length_m", "ate_rmse_percent_of_path", "track_wall_s", "track_peak_rss_mb", "note",
)


def run(ctx: StepContext) -> dict:
    import numpy as np
    import pandas as pd

    from ggd_flow.errors import CatalogError
    from ggd_flow.io.poses import poses_from_columns
    from ggd_flow.metrics.trajectory import ALIGNMENTS, evaluate_trajectory, path_length

    align = ctx.param("evaluate.align")
    if align not in ALIGNMENTS:
        raise CatalogError(f"parameter evaluate.align is {align!r}; use one of {', '.join(ALIGNMENTS)} (e.g. --params evaluate.align=sim3)")
    track = ctx.manifest("track") or {}
    nan = float("nan")
    row = {
        "seq": ctx.seq, "align": align, "pairs": 0, "scale": nan,
        "frames": len(ctx.load("frames_index")), "keyframes": len(ctx.load("keyframes")),
        "path_length_m": nan, "ate_rmse_percent_of_path": nan,
        "track_wall_s": float(track.get("wall_s", nan)), "track_peak_rss_mb": float(track.get("peak_rss_mb", nan)),
        "note": "no ground truth",
    }
    row.update({f"ate_{stat}_cm": nan for stat in ("rmse", "std", "mean", "median", "max")})
    counts = {"note": "no ground truth"}
    if ctx.has_input("gt_poses"):
        gt_times, gt_poses = poses_from_columns(ctx.load("gt_poses"), where=str(ctx.input_path("gt_poses")))  # [N], [N, 4, 4]
        ate = evaluate_trajectory(
            (gt_times, gt_poses), ctx.load("trajectory"), align,
            ctx.param("evaluate.max_time_difference"),
            reference_name=str(ctx.input_path("gt_poses")), estimate_name=str(ctx.input_path("trajectory")),
        )
        length = path_length(gt_poses)
        row.update({f"ate_{stat}_cm": 100.0 * ate[stat] for stat in ("rmse", "std", "mean", "median", "max")})
        row.update({
            "pairs": ate["pairs"], "scale": ate["scale"], "path_length_m": length,
            # A camera that never moves has no path to relate the error to.
            "ate_rmse_percent_of_path": 100.0 * ate["rmse"] / length if length > 0 else nan,
            "note": "",
        })
        counts = {"pairs": ate["pairs"], "ate_rmse_cm": round(row["ate_rmse_cm"], 3)}
    ctx.save("metrics", pd.DataFrame([row], columns=list(COLUMNS)))
    return counts


STAGE = Stage(
    name="evaluate",
    version="1",
    inputs=("frames_index", "trajectory", "keyframes"),
    optional_inputs=("gt_poses",),
    outputs=("metrics",),
    params=("evaluate",),
    run=run,
    description="per-sequence ATE of the tracked trajectory against ground truth, with tracking time and memory",
)
