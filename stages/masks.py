"""Stage ``masks``: per-frame motion probability and binary mask from the GMM, causally.

Each sequence streams in frame order through the model's FIFO queue, so frame t's mask depends
on frames <= t only. Writes ``04_masks/{seq}.zarr``: ``prob`` ``[N, H, W]`` float16 (bilinear
upsampling of the patch logits, the model's pixel refiner if it has one (with its memory input:
its own output of frame t-1 moved by the flow of frame t), sigmoid) and ``mask``
``[N, H, W]`` bool (Otsu per frame, empty when nothing moves, disk dilation of radius
``masks.dilation_radius``), at the size and in the order of ``frames.zarr``.

``masks.model: shipped`` uses ``ggd_flow/motion/weights/gmm_<backbone>.pt``, whose content is in the
fingerprint, so retraining the shipped model re-runs the stage.
``masks.model: trained`` uses ``data/models/gmm/<backbone>.pt`` from the ``gmm_train`` stage.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from ggd_flow.engine.stage import InputRef, Stage, StepContext

SHIPPED_WEIGHTS = Path(__file__).resolve().parents[1] / "ggd_flow" / "motion" / "weights"
MODEL_CHOICES = ("shipped", "trained")


def shipped_model_path(backbone: str) -> Path:
    return SHIPPED_WEIGHTS / f"gmm_{backbone}.pt"


def shipped_model_files(ctx: StepContext) -> list[Path]:
    """The shipped model's content enters the fingerprint, so retraining it re-runs the stage."""
    return [shipped_model_path(ctx.param("features.backbone"))] if ctx.param("masks.model") == "shipped" else []


def model_inputs(ctx: StepContext) -> list[InputRef]:
    return [InputRef("gmm_model", None)] if ctx.param("masks.model") == "trained" else []


def load_checkpoint(ctx: StepContext) -> tuple[dict, Path]:
    import torch

    from ggd_flow.errors import CatalogError, InputDataError

    choice = ctx.param("masks.model")
    if choice not in MODEL_CHOICES:
        raise CatalogError(f"masks.model is '{choice}'; use one of {list(MODEL_CHOICES)}")
    if choice == "trained":
        return ctx.load("gmm_model", None), ctx.input_path("gmm_model", None)
    backbone = ctx.param("features.backbone")
    path = shipped_model_path(backbone)
    if not path.exists():
        shipped = sorted(p.stem.removeprefix("gmm_") for p in SHIPPED_WEIGHTS.glob("gmm_*.pt"))
        raise InputDataError(
            f"no shipped motion model for backbone '{backbone}' ({path} is absent; shipped: {shipped}); "
            "train one with masks.model=trained (runs gmm_train), or use features.backbone=alike-n"
        )
    return torch.load(path, map_location="cpu", weights_only=True), path


def run(ctx: StepContext) -> dict:
    import numpy as np
    import torch
    import zarr

    from ggd_flow.engine.datasets import create_zarr_array
    from ggd_flow.errors import InputDataError
    from ggd_flow.motion.infer import check_compatible, load_gmm, load_refiner, predict_sequence

    if ctx.torch_threads:
        torch.set_num_threads(ctx.torch_threads)
    checkpoint, source = load_checkpoint(ctx)
    frames = ctx.load("frames")  # [N, H, W, 3] uint8, lazy
    features = ctx.load("features")  # [N, H', W', C] float16, lazy
    flow = ctx.load("flow")
    cues = flow["cue"]  # [N, H', W', 2] float32, lazy
    count, height, width = frames.shape[:3]
    attrs = dict(features.attrs)
    check_compatible(checkpoint, str(source), attrs.get("backbone"), int(features.shape[-1]), attrs.get("patch_size"),
                     cue_available=True)
    model = load_gmm(checkpoint, str(source))
    refiner = load_refiner(checkpoint, str(source))
    residuals = flow["residual"]  # [N, H, W, 2] float16 pixels, lazy; read only with a refiner
    flows = flow["flow"]  # [N, H, W, 2] float16 pixels t-1 -> t, lazy; read only by a refiner with memory
    if (features.shape[0] != count or cues.shape[:3] != features.shape[:3]
            or (refiner is not None and (residuals.shape[:3] != frames.shape[:3] or flows.shape[:3] != frames.shape[:3]))):
        raise InputDataError(
            f"{ctx.input_path('features')} {features.shape} / flow cue {cues.shape} / flow residual {residuals.shape} "
            f"/ flow {flows.shape} do not match {ctx.input_path('frames')} {frames.shape}; re-run the features and flow stages"
        )
    radius = int(ctx.param("masks.dilation_radius"))
    model_sha256 = hashlib.sha256(Path(source).read_bytes()).hexdigest()
    path = ctx.output_path("masks")
    prob_out = create_zarr_array(path, "prob", (count, height, width), "float16")
    mask_out = create_zarr_array(path, "mask", (count, height, width), "bool")
    use_cue = model.config.cue_channels > 0
    feature_stream = (np.asarray(features[i], np.float32) for i in range(count))
    cue_stream = (np.asarray(cues[i], np.float32) for i in range(count)) if use_cue else None
    moving_frames = 0
    pixel_streams = {}
    if refiner is not None:
        def frame_by_frame(array):  # a function, so each generator binds its own array
            return (np.asarray(array[i]) for i in range(count))

        pixel_streams = {"frames": frame_by_frame(frames), "residuals": frame_by_frame(residuals),
                         "flows": frame_by_frame(flows)}
    predictions = predict_sequence(model, feature_stream, cue_stream, (height, width), radius, refiner, **pixel_streams)
    for index, prediction in enumerate(ctx.progress(predictions, total=count)):
        prob_out[index] = prediction.prob.astype(np.float16)
        mask_out[index] = prediction.mask
        moving_frames += bool(prediction.mask.any())
    zarr.open_group(str(path), mode="a", zarr_format=3).attrs.update(
        {
            "model": ctx.param("masks.model"),
            "model_file": Path(source).name,
            "model_sha256": model_sha256,
            "backbone": checkpoint.get("backbone"),
            "queue_length": model.config.queue_length,
            "motion_cue": use_cue,
            "mask_feedback": model.config.mask_feedback,
            "pixel_refiner": refiner is not None,
            "refiner_memory": refiner is not None and refiner.config.use_previous,
            "threshold_rule": "Otsu per frame on prob (256 bins); empty when max(prob) < 0.5 or the Otsu class "
                              "means differ by < 0.2 (ggd_flow.motion.postprocess.binarize)",
            "dilation_radius": radius,
            "causal": True,
        }
    )
    return {"frames": int(count), "frames_with_motion": int(moving_frames)}


STAGE = Stage(
    name="masks",
    version="1",
    inputs=("frames", "features", "flow"),
    outputs=("masks",),
    params=("masks", "features.backbone"),
    extra_inputs=model_inputs,
    source_files=shipped_model_files,
    run=run,
    description="causal GMM motion probability and Otsu mask per frame (shipped or trained model)",
)
