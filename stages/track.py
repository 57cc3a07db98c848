"""Stage ``track``: camera poses by masked dense bundle adjustment (docs/tracking.md).

Writes, per sequence, under ``05_tracking/{seq}/``:

* ``trajectory.txt``: TUM format, one camera-to-world pose per frame of ``frames.zarr``;
* ``keyframes.parquet``: ``keyframe, index, timestamp, tx ty tz qx qy qz qw, mean_residual_px``;
* ``keyframe_depth.zarr``: ``inverse_depth`` and ``confidence`` ``[K, Hg, Wg]`` float32 on the solver's
  grid, ``grid_pixels`` ``[Hg, Wg, 2]``; attrs grid stride, intrinsics, scale (metric or normalised), and with a
  relative network prior ``relative_prior_affine`` (the (scale, shift) per keyframe mapping it to inverse depth);
* ``optimisation_log.parquet``: one row per Gauss-Newton iteration (phase, keyframes, cost, edges, time).
"""

from __future__ import annotations

from ggd_flow.engine.stage import InputRef, Stage, StepContext


def mask_inputs(ctx: StepContext) -> list[InputRef]:
    """The masks stage is an input only when tracking uses its masks."""
    return [InputRef("masks", ctx.seq)] if ctx.param("tracking.masks") == "gmm" else []


def network_depth_inputs(ctx: StepContext) -> list[InputRef]:
    """The depth stage (on demand) is an input only with ``tracking.depth_prior: network``."""
    return [InputRef("depth", ctx.seq)] if ctx.param("tracking.depth_prior") == "network" else []


def conditional_inputs(ctx: StepContext) -> list[InputRef]:
    """What tracking reads depending on its settings: the motion masks, the depth stage's prior."""
    return mask_inputs(ctx) + network_depth_inputs(ctx)


def external_depth_files(ctx: StepContext) -> list:
    """With an external depth prior, its files enter the fingerprint: new depth maps re-run tracking."""
    from ggd_flow.tracking.config import TrackingConfig

    path = TrackingConfig.from_params(dict(ctx.param("tracking"))).external_depth_path(ctx.seq)
    if path is None:
        return []
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else ([path] if path.exists() else [])


def run(ctx: StepContext) -> dict:
    import numpy as np
    import pandas as pd
    import torch
    import zarr

    from ggd_flow.errors import InputDataError
    from ggd_flow.geometry import intrinsics_from_attrs, intrinsics_to_attrs
    from ggd_flow.io.poses import pose_columns
    from ggd_flow.tracking.config import TrackingConfig
    from ggd_flow.tracking.inputs import prior_depth_frames, relative_prior, static_weight_frames
    from ggd_flow.tracking.tracker import track_sequence
    from ggd_flow.zarr_arrays import create_zarr_array

    config = TrackingConfig.from_params(dict(ctx.param("tracking")))
    if config.threads:  # 0 keeps the worker's share, which the engine's thread hook has set
        torch.set_num_threads(config.threads)
    frames = ctx.load("frames")  # [N, H, W, 3] uint8, lazy
    index = ctx.load("frames_index")
    count, height, width = frames.shape[:3]
    if len(index) != count:
        raise InputDataError(f"{ctx.input_path('frames_index')} has {len(index)} rows for {count} frames; re-run ingest")
    intrinsics = intrinsics_from_attrs(dict(frames.attrs))

    def sources(name: str):
        return ctx.load(name) if ctx.has_input(name) else None

    statics = static_weight_frames(config, ctx.seq, (count, height, width), sources("masks") if config.masks == "gmm" else None,
                                   sources("gt_masks"))
    network = sources("depth") if config.depth_prior == "network" else None
    priors = prior_depth_frames(config, ctx.seq, (count, height, width), sources("gt_depth"), index["source_file"].tolist(),
                                network)
    result = track_sequence(
        config, (frames[i] for i in ctx.progress(range(count), total=count)), statics, intrinsics, (height, width), priors,
        relative_prior=relative_prior(config, network),
    )

    ctx.save("trajectory", (index["timestamp"].to_numpy(), result.poses))
    keyframe_times = index["timestamp"].to_numpy()[result.keyframe_frames]
    # A pose table's "index" counts its rows; here it is the keyframe's frame index, and "keyframe" counts.
    columns = pose_columns(keyframe_times, result.poses[result.keyframe_frames])
    columns.update({"keyframe": columns["index"], "index": result.keyframe_frames, "mean_residual_px": result.keyframe_residual})
    ctx.save("keyframes", pd.DataFrame(columns)[["keyframe", "index", "timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw", "mean_residual_px"]])
    depth_path = ctx.output_path("keyframe_depth")
    rows, cols = result.grid_pixels.shape[:2]
    attrs = {
        "grid_stride": config.grid_stride,
        **intrinsics_to_attrs(intrinsics),
        "frame_size": [height, width],
        "scale": "metric (metres, from the depth prior)" if result.metric_scale else "normalised (mean inverse depth 1 over the first keyframes)",
        "keyframe_frames": result.keyframe_frames.tolist(),
    }
    if result.prior_affine is not None:
        # Mapping's D_est uses the same alignment; null for a keyframe whose fit never succeeded (JSON has no NaN).
        attrs["relative_prior_affine"] = [row if np.isfinite(row).all() else None for row in result.prior_affine.tolist()]
    grid = ("keyframe", "grid_row", "grid_col")
    create_zarr_array(depth_path, "inverse_depth", (len(result.keyframe_frames), rows, cols), "float32",
                      {"units": "1 / depth in the trajectory's units"}, dimension_names=grid)[:] = result.keyframe_inverse_depth
    create_zarr_array(depth_path, "confidence", (len(result.keyframe_frames), rows, cols), "float32",
                      {"meaning": "sum of the final robust weights of the observations of each grid pixel (0: unobserved)"},
                      dimension_names=grid)[:] = result.keyframe_confidence
    create_zarr_array(depth_path, "grid_pixels", (rows, cols, 2), "float32", {"meaning": "pixel (u, v) of each depth sample"},
                      dimension_names=("grid_row", "grid_col", "uv"))[:] = result.grid_pixels
    zarr.open_group(str(depth_path), mode="a", zarr_format=3).attrs.update(attrs)
    log_table = pd.DataFrame(result.log, columns=["phase", "keyframes", "window", "iteration", "cost", "accepted", "active_edges", "seconds"])
    ctx.save("tracking_log", log_table)
    return {
        "frames": int(count),
        "keyframes": int(len(result.keyframe_frames)),
        "iterations": int(len(log_table)),
        "warnings": len(result.warnings),
    }


STAGE = Stage(
    name="track",
    version="1",
    inputs=("frames", "frames_index"),
    optional_inputs=("gt_masks", "gt_depth"),
    extra_inputs=conditional_inputs,
    source_files=external_depth_files,
    outputs=("trajectory", "keyframes", "keyframe_depth", "tracking_log"),
    params=("tracking",),
    run=run,
    description="camera trajectory by masked dense bundle adjustment over keyframes",
)
