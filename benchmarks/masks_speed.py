"""Frames/s of the masks stage's computation for a 16x21 patch grid with L = 12 (no feature
extraction, no flow): the cached stream (each frame's keys/values projected once) against the
reference that re-projects all L queued frames for every frame, measured in the same run.

    nice -n 10 .venv/bin/python benchmarks/masks_speed.py [--frames 120] [--threads 1] [--repeats 3] [--model PATH]

Rows: model only (cached stream / uncached reference), the full per-frame path of the stage with its
default ``masks:`` settings (cached stream + bilinear upsampling to 224x294 + sigmoid + Otsu +
dilation), and that path with the pixel refiner (the model's own, or a default-config one) at
224x294, kept within ``masks.refiner_reach`` of the GMM's own mask.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from features import best_seconds  # noqa: E402  (benchmarks/features.py: fastest of repeats)
from ggd_flow.engine.memory import keep_freed_memory  # noqa: E402
from ggd_flow.motion.gmm import GMM, GMMConfig, GMMStream  # noqa: E402
from ggd_flow.motion.infer import InferenceOptions, load_gmm, load_refiner, predict_sequence  # noqa: E402
from ggd_flow.motion.masks import MasksConfig  # noqa: E402
from ggd_flow.motion.refine import MaskRefiner, RefinerConfig  # noqa: E402

GRID = (16, 21)
PATCH = 14


def uncached(model: GMM, features: torch.Tensor, cues: torch.Tensor) -> None:
    """Reference: every frame builds its zero-padded queue and calls ``forward`` (L projections per frame)."""
    L = model.config.queue_length
    padded = torch.cat([features.new_zeros((L,) + features.shape[1:]), features])
    padded_cues = torch.cat([cues.new_zeros((L,) + cues.shape[1:]), cues])
    prior = features.new_zeros((1,) + GRID) if model.config.mask_feedback else None
    with torch.no_grad():
        for t in range(features.shape[0]):
            logits = model(features[t : t + 1], padded[t : t + L][None], cues[t : t + 1], padded_cues[t : t + L][None], prior)
            prior = torch.sigmoid(logits) if prior is not None else None


def cached(model: GMM, features: torch.Tensor, cues: torch.Tensor) -> None:
    stream = GMMStream(model, GRID)
    for t in range(features.shape[0]):
        stream.step(features[t], cues[t])


FRAME_HW = (GRID[0] * PATCH, GRID[1] * PATCH)


STAGE_SETTINGS = MasksConfig()
STAGE_OPTIONS = STAGE_SETTINGS.inference_options()
"""The masks stage's defaults (queue padding, refiner reach: the GMM's own Otsu and a dilation more per frame)."""


PREVIOUS_OPTIONS = InferenceOptions(queue_padding="zeros", refiner_reach=None)
"""The stage's defaults before issue 18, for the same-run comparison the machine's noise calls for."""


def full_path(model: GMM, features: torch.Tensor, cues: torch.Tensor, refiner: MaskRefiner | None = None,
              frames: np.ndarray | None = None, residuals: np.ndarray | None = None, flows: np.ndarray | None = None,
              options: InferenceOptions = STAGE_OPTIONS) -> None:
    for _ in predict_sequence(model, features.numpy(), None if cues is None else cues.numpy(), FRAME_HW,
                              dilation_radius=STAGE_SETTINGS.dilation_radius, refiner=refiner, frames=frames,
                              residuals=residuals, flows=flows, options=options):
        pass


def matmul_seconds(repeats: int) -> float:
    """Fastest 1024^3 float32 matmul on the same threads: the reference the rows are divided by."""
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    return best_seconds(lambda: a @ b, repeats, "wall")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--model", default=None, help="a GMM checkpoint (default: a fresh default-config model)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # the allocator setting every pipeline step runs under
    torch.manual_seed(0)
    checkpoint = torch.load(args.model, map_location="cpu", weights_only=True) if args.model else None
    model = load_gmm(checkpoint, args.model) if checkpoint else GMM(GMMConfig(queue_length=12)).eval()
    refiner = (load_refiner(checkpoint, args.model) if checkpoint else None) or MaskRefiner(RefinerConfig()).eval()
    config = model.config
    assert config.queue_length == 12, f"the benchmark is defined for L = 12, the model has {config.queue_length}"
    features = torch.nn.functional.normalize(torch.randn((args.frames, *GRID, config.feature_dim)), dim=-1)
    cues = torch.randn((args.frames, *GRID, max(config.cue_channels, 1)))[..., : config.cue_channels]
    if not config.cue_channels:
        cues = None
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (args.frames, *FRAME_HW, 3), dtype=np.uint8)
    residuals = rng.normal(0, 1, (args.frames, *FRAME_HW, 2)).astype(np.float16)
    flows = rng.normal(0, 2, (args.frames, *FRAME_HW, 2)).astype(np.float16)

    def refined_path(model: GMM, features: torch.Tensor, cues: torch.Tensor) -> None:
        full_path(model, features, cues, refiner, frames, residuals, flows)

    def previous_refined_path(model: GMM, features: torch.Tensor, cues: torch.Tensor) -> None:
        full_path(model, features, cues, refiner, frames, residuals, flows, PREVIOUS_OPTIONS)

    paths = (("model, cached stream", cached), ("model, uncached reference", uncached),
             ("stage path (cached + upsample + Otsu + dilation)", full_path),
             ("stage path + pixel refiner", refined_path),
             ("the same before issue 18 (zero padding, no reach)", previous_refined_path))
    best = {name: float("inf") for name, _ in paths}
    for name, fn in paths:
        fn(model, features[:5], None if cues is None else cues[:5])  # warm-up
    # The machine is shared: interleave the paths and keep each one's fastest of --repeats runs.
    for _ in range(args.repeats):
        for name, fn in paths:
            began = time.perf_counter()
            fn(model, features, cues)
            best[name] = min(best[name], time.perf_counter() - began)
    reference = matmul_seconds(10)
    rows = [(name, args.frames / seconds, 1000 * seconds / args.frames) for name, seconds in best.items()]
    print(f"grid {GRID[0]}x{GRID[1]}, L={config.queue_length}, C={config.feature_dim}, model_dim={config.model_dim}, "
          f"cue={config.cue_channels}, threads={args.threads}, frames={args.frames}; "
          f"1024^3 float32 matmul {1000 * reference:.1f} ms")
    print(f"{'path':<52}{'frames/s':>10}{'ms/frame':>10}{'x matmul':>10}")
    for name, fps, ms in rows:
        print(f"{name:<52}{fps:>10.1f}{ms:>10.2f}{ms / (1000 * reference):>10.2f}")


if __name__ == "__main__":
    main()
