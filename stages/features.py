"""Stage ``features``: per-patch image features of every frame, for the motion model.

Writes ``03_features/{seq}.zarr``: one root array ``[N, H', W', C]`` float16, one frame per chunk,
on the patch grid of ``ggd_flow.features.grid`` (frames resized to multiples of
``features.patch_size``). Frames are streamed in batches of ``features.batch_size`` (null: a
default for the backbone and frame size). Attributes record the backbone, its weights' sha256,
input and frame sizes, the grid, the normalisation, the precision (fp32 or a bfloat16 mode),
whether torch.compile ran it and the batch size. See docs/features.md.
"""

from __future__ import annotations

from pathlib import Path

from ggd_flow.engine.stage import Stage, StepContext


def run(ctx: StepContext) -> dict:
    import numpy as np
    import torch

    from ggd_flow.engine.datasets import create_zarr_array
    from ggd_flow.errors import InputDataError
    from ggd_flow.features.extract import FeatureConfig, compile_backbone, extract_patch_features, load_backbone
    from ggd_flow.features.grid import feature_input_size, patch_grid_shape

    config = FeatureConfig.from_params(dict(ctx.param("features")))
    if config.threads > 0:
        torch.set_num_threads(config.threads)
    frames = ctx.load("frames")  # [N, H, W, 3] uint8, lazy
    if frames.ndim != 4 or frames.shape[3] != 3 or frames.dtype != np.uint8:
        raise InputDataError(
            f"{ctx.input_path('frames')} is {frames.shape} {frames.dtype}; expected [N, H, W, 3] uint8; re-run ingest"
        )
    count, height, width = frames.shape[:3]
    backbone = load_backbone(config.backbone, config.weights, config.device, precision=config.precision)
    batch_size = config.frames_per_batch((height, width))
    if config.compile:
        backbone = compile_backbone(backbone, batch_size)
    grid = patch_grid_shape((height, width), config.patch_size)
    attrs = {
        "meaning": "one feature vector per patch of the grid (row, col) of each frame",
        "reduce_in": "float32",  # float16 sums (dask's, xarray's) overflow
        "backbone": backbone.name,
        "weights_sha256": backbone.weights_sha256,
        "weights_file": backbone.weights_path.name,
        "frame_size": [int(height), int(width)],
        "input_size": list(feature_input_size((height, width), config.patch_size)),
        "patch_grid": list(grid),
        "patch_size": config.patch_size,
        "normalisation": backbone.normalisation,
        "precision": config.precision,
        "device": config.device,
        "compiled": config.compile,
        "batch_size": batch_size,
    }
    out = create_zarr_array(ctx.output_path("features"), None, (count, *grid, backbone.feature_dim), "float16", attrs,
                            dimension_names=("frame", "patch_row", "patch_col", "channel"))
    starts = range(0, count, batch_size)
    for start in ctx.progress(starts, total=len(starts), desc=f"batches of {batch_size} frames"):
        ctx.current_frame = start  # a failure is reported at the batch's first frame, not its batch index
        stop = min(start + batch_size, count)
        features = extract_patch_features(backbone, frames[start:stop], config.patch_size)
        out[start:stop] = features.astype(np.float16)
    return {"frames": int(count), "feature_dim": backbone.feature_dim}


def weights_files(ctx: StepContext) -> list[Path]:
    """The checkpoint whose content enters the fingerprint: a configured file, or the shipped one.

    A DINOv2 checkpoint found in the torch hub cache is the official, immutable file of that name,
    so the backbone name (a parameter) identifies it; finding it would mean importing torch here.
    """
    weights = ctx.param("features.weights")
    if weights:
        return [Path(weights).expanduser()]
    import ggd_flow

    shipped = Path(ggd_flow.__file__).parent / "features" / "weights" / f"{ctx.param('features.backbone')}.pth"
    return [shipped] if shipped.exists() else []


STAGE = Stage(
    name="features",
    version="1",
    inputs=("frames",),
    outputs=("features",),
    params=("features",),
    source_files=weights_files,
    run=run,
    description="per-patch backbone features (ALIKE-n shipped, or DINOv2 with local weights) on the patch grid",
)
