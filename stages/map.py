"""Stage ``map``: the 3D Gaussian map over the tracked keyframes, and every frame rendered from it (docs/mapping.md).

Writes, per sequence, under ``06_map/{seq}/``:

* ``point_cloud.ply``: the Gaussians in the standard 3D Gaussian Splatting layout (ggd_flow.mapping.ply);
* ``renders.zarr``: ``rgb`` ``[N, H, W, 3]`` uint8 and ``depth`` ``[N, H, W]`` float32 (expected camera z in the
  trajectory's units, 0 where nothing is drawn), every frame of ``frames.zarr`` rendered from its tracked pose;
* ``uncertainty.zarr``: ``uncertainty`` ``[N, H, W]`` float16, U of every frame (ones without the uncertainty model);
* ``mapping_log.parquet``: one row per optimisation step (ggd_flow.mapping.mapper.LOG_COLUMNS).
"""

from __future__ import annotations

from ggd_flow.engine.stage import InputRef, Stage, StepContext
from stages.track import external_depth_files, network_depth_inputs


def conditional_inputs(ctx: StepContext) -> list[InputRef]:
    """The masks stage is an input only when mapping uses its masks, the features only for the uncertainty MLP, the
    depth stage only for a network prior as D_est."""
    refs = [InputRef("masks", ctx.seq)] if ctx.param("mapping.masks") == "gmm" else []
    refs += network_depth_inputs(ctx) if ctx.param("mapping.depth") == "prior" else []
    return refs + ([InputRef("features", ctx.seq)] if ctx.param("mapping.uncertainty") else [])


def run(ctx: StepContext) -> dict:
    import numpy as np
    import pandas as pd
    import torch

    from ggd_flow.depth.alignment import aligned_depth
    from ggd_flow.errors import CatalogError, InputDataError
    from ggd_flow.geometry import intrinsics_from_attrs
    from ggd_flow.mapping.config import MappingConfig
    from ggd_flow.mapping.inputs import dynamic_mask_source, upsample_keyframe_depth
    from ggd_flow.mapping.mapper import LOG_COLUMNS, KeyframeView, Mapper
    from ggd_flow.tracking.config import TrackingConfig
    from ggd_flow.tracking.inputs import prior_depth_frames, relative_prior
    from ggd_flow.zarr_arrays import create_zarr_array

    config = MappingConfig.from_params(dict(ctx.param("mapping")))
    if config.threads:  # 0 keeps the worker's share, which the engine's thread hook has set
        torch.set_num_threads(config.threads)
    frames = ctx.load("frames")  # [N, H, W, 3] uint8, lazy
    count, height, width = frames.shape[:3]
    index = ctx.load("frames_index")
    _, poses = ctx.load("trajectory")  # [N], [N, 4, 4] camera-to-world
    features = ctx.load("features") if config.uncertainty else None  # [N, H', W', C] float16, lazy
    keyframe_depth = ctx.load("keyframe_depth")
    keyframe_frames = ctx.load("keyframes")["index"].to_numpy()
    lengths = [("trajectory", len(poses)), ("frames_index", len(index))] + ([("features", features.shape[0])] if features is not None else [])
    for what, length in lengths:
        if length != count:
            raise InputDataError(f"sequence '{ctx.seq}': {what} has {length} frames for {count} in frames.zarr; re-run its stage")
    if list(keyframe_depth.attrs.get("keyframe_frames", [])) != keyframe_frames.tolist():
        raise InputDataError(f"{ctx.input_path('keyframe_depth')} does not match {ctx.input_path('keyframes')}; re-run track")

    tracking = TrackingConfig.from_params(dict(ctx.param("tracking")))
    if config.depth == "prior":
        if tracking.depth_prior == "none":
            raise CatalogError("mapping.depth is prior but tracking.depth_prior is none; set tracking.depth_prior or use mapping.depth: tracked")
        network = ctx.load("depth") if tracking.depth_prior == "network" else None
        priors = prior_depth_frames(tracking, ctx.seq, (count, height, width), ctx.load("gt_depth") if ctx.has_input("gt_depth") else None,
                                    index["source_file"].tolist(), network)
        wanted = set(keyframe_frames.tolist())
        prior_depth = {frame: depth for frame, depth in enumerate(priors) if frame in wanted}
        if relative_prior(tracking, network):  # the tracker's final scale and shift of each keyframe
            affine = keyframe_depth.attrs.get("relative_prior_affine")
            if affine is None or len(affine) != len(keyframe_frames):
                raise InputDataError(f"{ctx.input_path('keyframe_depth')} has no scale and shift per keyframe for the relative "
                                     "depth prior; re-run track")
            # A keyframe whose fit never succeeded (null) has no prior depth: nothing known, as a hole in a metric prior.
            prior_depth = {frame: aligned_depth(prior_depth[frame], *affine[number]) if affine[number] is not None
                           else np.zeros_like(prior_depth[frame]) for number, frame in enumerate(keyframe_frames)}
    dynamic = dynamic_mask_source(config, ctx.seq, (count, height, width), ctx.load("masks") if config.masks == "gmm" else None,
                                  ctx.load("gt_masks") if ctx.has_input("gt_masks") else None)

    intrinsics = torch.as_tensor(intrinsics_from_attrs(dict(frames.attrs)), dtype=torch.float32)
    mapper = Mapper(config, intrinsics, (height, width), int(features.shape[-1]) if features is not None else 1)
    inverse_depth, confidence = keyframe_depth["inverse_depth"], keyframe_depth["confidence"]

    def to_tensor(array) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array))

    def frame_features(frame: int) -> torch.Tensor:  # [H', W', C]; a placeholder the mapper ignores without uncertainty
        return to_tensor(features[frame]).float() if features is not None else torch.zeros((1, 1, 1))

    for number, frame in enumerate(ctx.progress(keyframe_frames.tolist(), total=len(keyframe_frames), desc="keyframes")):
        depth = prior_depth[frame] if config.depth == "prior" else upsample_keyframe_depth(inverse_depth[number], confidence[number], (height, width))
        mapper.add_keyframe(KeyframeView(
            frame=frame, rgb=to_tensor(frames[frame]).float() / 255.0, dynamic=to_tensor(dynamic(frame)), depth=to_tensor(depth),
            features=frame_features(frame), camera_to_world=to_tensor(poses[frame]).float(),
        ))
    mapper.refine(lambda steps: ctx.progress(steps, total=len(steps), desc="refinement steps"))

    gaussians = mapper.gaussians
    ctx.save("gaussians", gaussians.ply_arrays())
    attrs = {"frames": "every frame of frames.zarr, rendered from its tracked pose", "keyframe_frames": keyframe_frames.tolist()}
    renders_path, uncertainty_path = ctx.output_path("renders"), ctx.output_path("uncertainty")
    per_pixel = ("frame", "y", "x")
    rgb_out = create_zarr_array(renders_path, "rgb", (count, height, width, 3), "uint8",
                                {"units": "sRGB 0..255, exposure of the frame's keyframe applied", **attrs}, per_pixel + ("rgb",))
    depth_out = create_zarr_array(renders_path, "depth", (count, height, width), "float32",
                                  {"units": "camera z in the trajectory's units; 0 where no Gaussian is drawn", **attrs}, per_pixel)
    uncertainty_out = create_zarr_array(uncertainty_path, "uncertainty", (count, height, width), "float16",
                                        {"meaning": "U of the uncertainty MLP (> 0; high = distractor); 1 without it",
                                         "reduce_in": "float32", **attrs}, per_pixel)
    for frame in ctx.progress(range(count), total=count, desc="renders"):
        rgb, depth = mapper.render_frame(frame, to_tensor(poses[frame]).float())
        rgb_out[frame] = (rgb.cpu().numpy() * 255.0 + 0.5).astype(np.uint8)
        depth_out[frame] = depth.cpu().numpy()
        uncertainty_out[frame] = mapper.uncertainty_map(frame_features(frame)).cpu().numpy().astype(np.float16)
    log = pd.DataFrame(mapper.log, columns=list(LOG_COLUMNS))
    ctx.save("mapping_log", log)
    final = log[log["phase"] == "final"]
    return {
        "keyframes": int(len(keyframe_frames)),
        "gaussians": len(gaussians),
        "steps": int(len(log)),
        "final_psnr_static_db": round(float(final["psnr_static_db"].tail(50).mean()), 2) if len(final) else None,
    }


STAGE = Stage(
    name="map",
    version="1",
    inputs=("frames", "frames_index", "trajectory", "keyframes", "keyframe_depth"),
    optional_inputs=("gt_masks", "gt_depth"),
    extra_inputs=conditional_inputs,
    source_files=external_depth_files,
    outputs=("gaussians", "renders", "uncertainty", "mapping_log"),
    params=("mapping", "tracking"),
    run=run,
    description="3D Gaussian map over the tracked keyframes (uncertainty, KD-tree fill, adaptive SSIM) and every frame rendered",
)
