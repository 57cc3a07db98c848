"""Stage ``depth``: a monocular depth prior for every frame, Depth Anything V2 (docs/depth.md). On demand.

Writes ``03_depth/{seq}.zarr``: one root array ``[N, H, W]`` float32 at the frames' size, one frame per chunk:
relative inverse depth (>= 0, up to a per-frame scale and shift; larger = nearer) for ``depth.head: relative``,
metres for the metric heads. Attributes say which (``output``), the checkpoint's file and sha256, the network's
input size and precision. Frames are streamed in batches of ``depth.batch_size``; only one batch is in memory.

Runs only when asked for (``ggd-flow run --stage depth``) or when a step needs it
(``tracking.depth_prior: network``). The checkpoint is never downloaded: without it the run stops before its
first step with a message naming the file, where it comes from and where to put it.
"""

from __future__ import annotations

from pathlib import Path

from ggd_flow.engine.stage import Stage, StepContext


def config(ctx: StepContext):
    from ggd_flow.depth.config import DepthConfig

    return DepthConfig.from_params(dict(ctx.param("depth")))


def weights_files(ctx: StepContext) -> list[Path]:
    """The checkpoint's content enters the fingerprint: another file re-runs the stage."""
    from ggd_flow.depth.weights import weights_path

    path = weights_path(config(ctx))
    return [path] if path.is_file() else []


def check_weights(ctx: StepContext) -> list[str]:
    from ggd_flow.depth.weights import missing_weights_message

    problem = missing_weights_message(config(ctx))
    return [problem] if problem else []


def run(ctx: StepContext) -> dict:
    import numpy as np
    import torch

    from ggd_flow.depth.depth_anything import depth_input_size, predict_depth
    from ggd_flow.depth.weights import load_depth_model
    from ggd_flow.errors import InputDataError
    from ggd_flow.zarr_arrays import create_zarr_array

    settings = config(ctx)
    if settings.threads > 0:
        torch.set_num_threads(settings.threads)
    frames = ctx.load("frames")  # [N, H, W, 3] uint8, lazy
    if frames.ndim != 4 or frames.shape[3] != 3 or frames.dtype != np.uint8:
        raise InputDataError(
            f"{ctx.input_path('frames')} is {frames.shape} {frames.dtype}; expected [N, H, W, 3] uint8; re-run ingest"
        )
    count, height, width = frames.shape[:3]
    model = load_depth_model(settings)
    metric = settings.metric_max_depth is not None
    attrs = {
        "output": "metric" if metric else "relative",
        "units": "metres" if metric else "relative inverse depth (larger = nearer), up to a per-frame scale and shift",
        "range": [0.0, settings.metric_max_depth] if metric else [0.0, None],
        "network": f"Depth Anything V2 {settings.encoder}",
        "head": settings.head,
        "max_depth": settings.metric_max_depth,
        "weights_file": model.weights_path.name,
        "weights_sha256": model.weights_sha256,
        "frame_size": [int(height), int(width)],
        "input_size": list(depth_input_size((height, width), settings.input_size)),
        "preprocessing": "rgb / 255, bicubic resize (shorter side to the input size, multiples of 14), ImageNet "
                         "normalisation; output resized back bilinearly (corners aligned)",
        "precision": settings.precision,
        "device": settings.device,
        "batch_size": settings.batch_size,
    }
    out = create_zarr_array(ctx.output_path("depth"), None, (count, height, width), "float32", attrs,
                            dimension_names=("frame", "y", "x"))
    starts = range(0, count, settings.batch_size)
    for start in ctx.progress(starts, total=len(starts), desc=f"batches of {settings.batch_size} frames"):
        ctx.current_frame = start  # a failure is reported at the batch's first frame, not its batch index
        stop = min(start + settings.batch_size, count)
        depth = predict_depth(model.module, np.asarray(frames[start:stop]), settings.input_size)
        if not np.isfinite(depth).all():
            raise InputDataError(f"Depth Anything V2 gave non-finite depth for frames {start}..{stop - 1} of "
                                 f"{ctx.input_path('frames')}; check the checkpoint {model.weights_path}", frame=start)
        out[start:stop] = depth
    return {"frames": int(count), "input_size": attrs["input_size"]}


STAGE = Stage(
    name="depth",
    version="1",
    inputs=("frames",),
    outputs=("depth",),
    params=("depth",),
    source_files=weights_files,
    check_inputs=check_weights,
    on_demand=True,
    run=run,
    description="monocular depth prior of every frame (Depth Anything V2, official weights); on demand",
)
