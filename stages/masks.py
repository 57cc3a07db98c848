"""Stage ``masks``: per-frame motion probability and binary mask from the GMM, causally.

Each sequence streams in frame order through the model's FIFO queue, so frame t's mask depends
on frames <= t only. Writes ``04_masks/{seq}.zarr``: ``prob`` ``[N, H, W]`` float32 (bilinear
upsampling of the patch logits, the model's pixel refiner if it has one (with its memory input:
its own output of frame t-1 moved by the flow of frame t), sigmoid) and ``mask``
``[N, H, W]`` bool (Otsu per frame, empty when nothing moves, disk dilation of radius
``masks.dilation_radius``, kept within ``masks.refiner_reach`` of the GMM's own mask, or with
``masks.refiner_regions`` each region that reaches into it whole), at the size and in the order of
``frames.zarr``. ``masks.queue_padding`` says what the queue holds before frame 0.

``masks.model: shipped`` uses ``ggd_flow/motion/weights/gmm_<backbone>.pt``, whose content is in the
fingerprint, so retraining the shipped model re-runs the stage.
``masks.model: trained`` uses ``data/models/gmm/<backbone>.pt`` from the ``gmm_train`` stage.
"""

from __future__ import annotations

from pathlib import Path

from ggd_flow.engine.stage import InputRef, Stage, StepContext


def shipped_model_files(ctx: StepContext) -> list[Path]:
    """The shipped model's content enters the fingerprint, so retraining it re-runs the stage."""
    from ggd_flow.motion.masks import MasksConfig, shipped_model_path

    shipped = MasksConfig.from_params(ctx.param("masks")).model == "shipped"
    return [shipped_model_path(ctx.param("features.backbone"))] if shipped else []


def model_inputs(ctx: StepContext) -> list[InputRef]:
    from ggd_flow.motion.masks import MasksConfig

    return [InputRef("gmm_model", None)] if MasksConfig.from_params(ctx.param("masks")).model == "trained" else []


def run(ctx: StepContext) -> dict:
    import hashlib

    import numpy as np
    import torch
    import zarr

    from ggd_flow.engine.datasets import create_zarr_array
    from ggd_flow.motion.infer import load_for_features, predict_stored_sequence
    from ggd_flow.motion.masks import MasksConfig, existing_shipped_model, mask_attributes

    config = MasksConfig.from_params(ctx.param("masks"))
    if config.model == "trained":
        checkpoint, source = ctx.load("gmm_model", None), ctx.input_path("gmm_model", None)
    else:
        source = existing_shipped_model(ctx.param("features.backbone"))
        checkpoint = torch.load(source, map_location="cpu", weights_only=True)
    frames = ctx.load("frames")  # [N, H, W, 3] uint8, lazy
    features = ctx.load("features")  # [N, H', W', C] float16, lazy
    model, refiner = load_for_features(checkpoint, str(source), dict(features.attrs), int(features.shape[-1]))
    predictions = predict_stored_sequence(model, refiner, frames, features, ctx.load("flow"), config.dilation_radius,
                                          str(ctx.input_path("features")), str(ctx.input_path("frames")),
                                          config.inference_options())
    count, height, width = frames.shape[:3]
    path = ctx.output_path("masks")
    # float32, not float16: dask and xarray sum a float16 array in float16, whose sums overflow (a mean of nan or inf).
    prob_out = create_zarr_array(path, "prob", (count, height, width), "float32",
                                 {"meaning": "probability that the pixel moves independently of the camera", "range": [0.0, 1.0]},
                                 dimension_names=("frame", "y", "x"))
    mask_out = create_zarr_array(path, "mask", (count, height, width), "bool",
                                 {"meaning": "True = independently moving (the probability thresholded and dilated)"},
                                 dimension_names=("frame", "y", "x"))
    moving_frames = 0
    for index, prediction in enumerate(ctx.progress(predictions, total=count)):
        prob_out[index] = prediction.prob.astype(np.float32)
        mask_out[index] = prediction.mask
        moving_frames += bool(prediction.mask.any())
    model_sha256 = hashlib.sha256(Path(source).read_bytes()).hexdigest()
    zarr.open_group(str(path), mode="a", zarr_format=3).attrs.update(
        mask_attributes(config, Path(source), model_sha256, checkpoint, model, refiner))
    return {"frames": int(count), "frames_with_motion": int(moving_frames)}


STAGE = Stage(
    name="masks",
    version="3",
    inputs=("frames", "features", "flow"),
    outputs=("masks",),
    params=("masks", "features.backbone"),
    extra_inputs=model_inputs,
    source_files=shipped_model_files,
    run=run,
    description="causal GMM motion probability and Otsu mask per frame (shipped or trained model)",
)
