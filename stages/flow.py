"""Stage ``flow``: dense optical flow t-1 -> t, its ego-motion residual and the pooled motion cue.

Writes ``03_flow/{seq}.zarr``, a group of frame-chunked arrays: ``flow`` and ``residual``
(``[N, H, W, 2]`` float16, pixels), ``cue`` (``[N, H', W', 2]`` float32 on the feature patch grid,
in units of 1 % of the image diagonal) and ``valid`` (``[N]`` bool, False for frame 0, which has no
previous frame). Frames are streamed (only t-1 and t are held). See docs/motion_cue.md.
"""

from __future__ import annotations

from ggd_flow.engine.stage import Stage, StepContext


def run(ctx: StepContext) -> dict:
    import numpy as np
    import zarr

    from ggd_flow.engine.datasets import create_zarr_array
    from ggd_flow.errors import InputDataError
    from ggd_flow.features.grid import patch_grid_shape
    from ggd_flow.motion.flow import CUE_UNIT_OF_DIAGONAL, FlowConfig, cue_scale, motion_frames

    config = FlowConfig.from_params(dict(ctx.param("flow")))
    frames = ctx.load("frames")  # [N, H, W, 3] uint8, lazy
    if frames.ndim != 4 or frames.shape[3] != 3:
        raise InputDataError(f"{ctx.input_path('frames')} has shape {frames.shape}; expected [N, H, W, 3]; re-run ingest")
    count, height, width = frames.shape[:3]
    grid = patch_grid_shape((height, width), config.patch_size)
    path = ctx.output_path("flow")
    pixels = ("frame", "y", "x", "component")
    # float16 sums (dask's, xarray's) overflow: the arrays say to reduce them in float32.
    flow_out = create_zarr_array(path, "flow", (count, height, width, 2), "float16", {
        "units": "pixels", "meaning": "(dx, dy) that takes each pixel of frame t-1 to frame t", "reduce_in": "float32"},
        dimension_names=pixels)
    residual_out = create_zarr_array(path, "residual", (count, height, width, 2), "float16", {
        "units": "pixels", "meaning": "(dx, dy) of the flow that the camera's motion does not explain", "reduce_in": "float32"},
        dimension_names=pixels)
    cue_out = create_zarr_array(path, "cue", (count, *grid, 2), "float32", {
        "units": "percent of the image diagonal", "meaning": "the residual (dx, dy) averaged over each feature patch"},
        dimension_names=("frame", "patch_row", "patch_col", "component"))
    valid = np.zeros(count, bool)
    inlier_fractions = []
    parallax_frames = 0  # frames where plane plus parallax found an epipole (the rest: the homography)
    stream = (frames[index] for index in range(count))
    for index, motion in enumerate(ctx.progress(motion_frames(stream, config), total=count)):
        flow_out[index] = motion.flow.astype(np.float16)
        residual_out[index] = motion.residual.astype(np.float16)
        cue_out[index] = motion.cue
        valid[index] = motion.valid
        if motion.valid:
            inlier_fractions.append(motion.inlier_fraction)
            parallax_frames += motion.ego_motion == "plane_parallax"
    create_zarr_array(path, "valid", (count,), "bool", {"meaning": "True = the frame has a previous frame (False for frame 0)"},
                      dimension_names=("frame",))[:] = valid
    zarr.open_group(str(path), mode="a", zarr_format=3).attrs.update(
        {
            "method": "opencv-dis",
            "preset": config.dis_preset,
            "dis_finest_scale": config.dis_finest_scale,
            "dis_patch_size": config.dis_patch_size,
            "dis_patch_stride": config.dis_patch_stride,
            "ego_motion": config.ego_motion,
            "sample_step": config.sample_step,
            "ransac_threshold": config.ransac_threshold,
            "grid": list(grid),
            "patch_size": config.patch_size,
            "cue_unit_pixels": cue_scale((height, width)),
            "cue_unit": f"{CUE_UNIT_OF_DIAGONAL} x image diagonal",
            "direction": "flow[t] maps pixels of frame t-1 to frame t; frame 0 is zeros (valid=False)",
        }
    )
    mean_inliers = float(np.mean(inlier_fractions)) if inlier_fractions else 0.0
    summary = {"frames": int(count), "valid_frames": int(valid.sum()), "mean_inlier_fraction": round(mean_inliers, 4)}
    if config.ego_motion == "plane_parallax":
        summary["plane_parallax_frames"] = parallax_frames
    return summary


STAGE = Stage(
    name="flow",
    version="1",
    inputs=("frames",),
    outputs=("flow",),
    params=("flow",),
    run=run,
    description="DIS optical flow t-1 -> t, ego-motion residual and the motion cue on the patch grid",
)
