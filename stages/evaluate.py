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
not under the GMM mask; ``render_mask_source`` says which. ``lpips_static`` is LPIPS on the same static pixels
(ggd_flow.metrics.lpips, network ``evaluate.lpips``) when its weight files are there
(ggd_flow.metrics.lpips_weights); otherwise it is NaN and ``note`` says which file is missing and where to get it.
"""

from __future__ import annotations

from ggd_flow.engine.stage import InputRef, Stage, StepContext

COLUMNS = (
    "seq", "align", "ate_rmse_cm", "ate_std_cm", "ate_mean_cm", "ate_median_cm", "ate_max_cm", "pairs", "scale",
    "frames", "keyframes", "path_length_m", "ate_rmse_percent_of_path", "track_wall_s", "track_peak_rss_mb",
    "psnr_static_db", "ssim_static", "lpips_static", "render_mask_source", "render_frames", "map_wall_s", "map_peak_rss_mb", "note",
)
RENDER_COLUMNS = ("frame", "keyframe", "static_fraction", "psnr_static_db", "ssim_static", "lpips_static")
LPIPS_OFF_NOTE = "LPIPS off (evaluate.lpips: none)"


def lpips_files(ctx: StepContext):
    """The LPIPS weight files the parameters point at (None for ``evaluate.lpips: none``)."""
    from ggd_flow.metrics.lpips_weights import lpips_files as find

    return find(ctx.param("evaluate.lpips"), ctx.param("evaluate.lpips_backbone"), ctx.param("evaluate.lpips_heads"))


def lpips_note(ctx: StepContext) -> str:
    """What the row's note says about LPIPS: '' when it is computed, else why not."""
    files = lpips_files(ctx)
    return LPIPS_OFF_NOTE if files is None else files.missing_reason()


def join_notes(*parts: str) -> str:
    """The row's note: its non-empty parts joined by '; '."""
    return "; ".join(part for part in parts if part)


def weight_files(ctx: StepContext) -> list:
    """LPIPS's weight files that exist: evaluate reruns when they appear, change or go."""
    files = lpips_files(ctx)
    return [] if files is None else files.existing()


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
    row["note"] = join_notes(row["note"], lpips_note(ctx) if rendered else "no renders")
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
    lpips = load_lpips(ctx)
    rows = []
    for frame in ctx.progress(range(frames.shape[0]), total=frames.shape[0]):
        static = ~np.asarray(dynamic[frame], bool)
        render, image = np.asarray(renders[frame]), np.asarray(frames[frame])
        psnr, ssim = static_psnr_ssim(render, image, static)
        perceptual = static_lpips(lpips, render, image, static) if lpips is not None else nan
        rows.append((frame, frame in keyframes, float(static.mean()), psnr, ssim, perceptual))
    table = pd.DataFrame(rows, columns=list(RENDER_COLUMNS))
    ctx.save("render_metrics", table)
    scored = table[np.isfinite(table["psnr_static_db"])]
    row.update({"psnr_static_db": float(scored["psnr_static_db"].mean()), "ssim_static": float(scored["ssim_static"].mean()),
                "lpips_static": float(scored["lpips_static"].mean()), "render_mask_source": source, "render_frames": int(len(scored))})
    return row


def load_lpips(ctx: StepContext):
    """The LPIPS network when its weight files are there, else None (the note says why)."""
    import torch

    from ggd_flow.metrics.lpips import build_lpips

    files = lpips_files(ctx)
    if files is None or not files.available():
        return None
    where = f"{files.backbone} and {files.heads}"
    return build_lpips(files.net, torch.load(files.backbone, map_location="cpu", weights_only=True),
                       torch.load(files.heads, map_location="cpu", weights_only=True), where=where)


def static_lpips(lpips, render, image, static) -> float:
    """LPIPS of one render ([H, W, 3] uint8) against its frame on the static pixels ([H, W] bool)."""
    import torch

    def as_batch(pixels) -> torch.Tensor:  # [1, 3, H, W] in [0, 1]
        return torch.from_numpy(pixels).permute(2, 0, 1)[None].float() / 255.0

    with torch.inference_mode():
        return float(lpips(as_batch(render), as_batch(image), torch.from_numpy(static)[None, None])[0])


STAGE = Stage(
    name="evaluate",
    version="3",
    inputs=("frames_index", "trajectory", "keyframes"),
    optional_inputs=("gt_poses", "frames", "renders", "gt_masks"),
    extra_inputs=mask_inputs,
    outputs=("metrics", "render_metrics"),
    optional_outputs=("render_metrics",),
    params=("evaluate", "mapping.masks"),
    source_files=weight_files,
    run=run,
    description="per-sequence ATE of the tracked trajectory and PSNR / SSIM of the renders on static regions",
)
