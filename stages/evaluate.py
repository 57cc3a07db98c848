"""Stage ``evaluate``: absolute trajectory error of the tracked camera path and rendering quality on static
regions, one row per sequence.

Writes ``07_eval/{seq}.parquet`` with the columns of ``COLUMNS``. The estimate (``trajectory``) is
matched to ``gt_poses`` by timestamp within ``evaluate.max_time_difference`` seconds and aligned
with ``evaluate.align`` (see ggd_flow.metrics.trajectory, which computes every number as evo
does). ``path_length_m`` is that of the whole ground-truth path. Without ground truth the ATE
columns are NaN and ``note`` says 'no ground truth'. ``track_wall_s`` and ``track_peak_rss_mb`` come
from the track step's manifest, ``map_wall_s`` and ``map_peak_rss_mb`` from the map step's.

Rendering (when the map stage wrote ``renders``): PSNR and SSIM of every frame's render against the frame on
its static pixels (ggd_flow.metrics.rendering), per frame in ``07_eval/render/{seq}.parquet`` (``frame,
keyframe, static_fraction, psnr_static_db, ssim_static``) and their means over all frames here (over frames
whose static region is not empty). Static = not under the ground-truth mask where the sequence has one, else
not under the GMM mask; ``render_mask_source`` says which. ``lpips_static`` is NaN and ``note`` says why:
LPIPS needs pretrained backbone weights that cannot be downloaded here.
"""

from __future__ import annotations

from ggd_flow.engine.stage import InputRef, Stage, StepContext

COLUMNS = (
    "seq", "align", "ate_rmse_cm", "ate_std_cm", "ate_mean_cm", "ate_median_cm", "ate_max_cm", "pairs", "scale",
    "frames", "keyframes", "path_length_m", "ate_rmse_percent_of_path", "track_wall_s", "track_peak_rss_mb",
    "psnr_static_db", "ssim_static", "lpips_static", "render_mask_source", "render_frames", "map_wall_s", "map_peak_rss_mb", "note",
)
RENDER_COLUMNS = ("frame", "keyframe", "static_fraction", "psnr_static_db", "ssim_static")
LPIPS_NOTE = "LPIPS unavailable (needs pretrained backbone weights)"


def mask_inputs(ctx: StepContext) -> list[InputRef]:
    """The GMM masks are an input when the map used them (then they exist); otherwise they are read if present.

    Ground-truth masks take precedence either way; a sequence without them is scored on the GMM masks.
    """
    return [InputRef("masks", ctx.seq)] if ctx.param("mapping.masks") == "gmm" else []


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
    row.update(rendering_row(ctx))
    rendered = row["render_mask_source"] != ""  # set exactly when there were renders to score
    if rendered:
        counts["psnr_static_db"] = round(row["psnr_static_db"], 2)
    row["note"] = "; ".join(part for part in (row["note"], LPIPS_NOTE if rendered else "no renders") if part)
    ctx.save("metrics", pd.DataFrame([row], columns=list(COLUMNS)))
    return counts


def rendering_row(ctx: StepContext) -> dict:
    """The rendering columns of the metrics row; writes the per-frame table when there are renders."""
    import numpy as np
    import pandas as pd

    from ggd_flow.errors import InputDataError
    from ggd_flow.metrics.rendering import static_psnr_ssim

    mapped = ctx.manifest("map") or {}
    nan = float("nan")
    row = {"psnr_static_db": nan, "ssim_static": nan, "lpips_static": nan, "render_mask_source": "", "render_frames": 0,
           "map_wall_s": float(mapped.get("wall_s", nan)), "map_peak_rss_mb": float(mapped.get("peak_rss_mb", nan))}
    if not ctx.has_input("renders"):
        return row
    frames, renders = ctx.load("frames"), ctx.load("renders")["rgb"]
    if renders.shape != frames.shape:
        raise InputDataError(f"{ctx.input_path('renders')}: rgb is {renders.shape} but the frames are {frames.shape}; re-run map")
    source = "gt" if ctx.has_input("gt_masks") else "gmm"
    if source == "gmm" and not ctx.has_input("masks"):
        raise InputDataError(f"sequence '{ctx.seq}' has neither ground-truth nor motion masks to find its static pixels; "
                             f"run: ggd-flow run --stage masks --seq {ctx.seq}")
    dynamic = ctx.load("gt_masks") if source == "gt" else ctx.load("masks")["mask"]
    keyframes = set(ctx.load("keyframes")["index"].tolist())
    rows = []
    for frame in ctx.progress(range(frames.shape[0]), total=frames.shape[0]):
        static = ~np.asarray(dynamic[frame], bool)
        psnr, ssim = static_psnr_ssim(np.asarray(renders[frame]), np.asarray(frames[frame]), static)
        rows.append((frame, frame in keyframes, float(static.mean()), psnr, ssim))
    table = pd.DataFrame(rows, columns=list(RENDER_COLUMNS))
    ctx.save("render_metrics", table)
    scored = table[np.isfinite(table["psnr_static_db"])]
    row.update({"psnr_static_db": float(scored["psnr_static_db"].mean()), "ssim_static": float(scored["ssim_static"].mean()),
                "render_mask_source": source, "render_frames": int(len(scored))})
    return row


STAGE = Stage(
    name="evaluate",
    version="2",
    inputs=("frames_index", "trajectory", "keyframes"),
    optional_inputs=("gt_poses", "frames", "renders", "gt_masks"),
    extra_inputs=mask_inputs,
    outputs=("metrics", "render_metrics"),
    optional_outputs=("render_metrics",),
    params=("evaluate", "mapping.masks"),
    run=run,
    description="per-sequence ATE of the tracked trajectory and PSNR / SSIM of the renders on static regions",
)
