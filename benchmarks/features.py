"""Feature extraction speed per backbone, frame size and precision, against a large matmul.

    .venv/bin/python benchmarks/features.py [--batch-size 0 [8 16 ...]] [--repeats 5] [--rounds 1] [--threads 0]
        [--cases dinov2_vits14:224x294] [--precisions bf16] [--compile]

Prints one markdown table row per (backbone, frame size, precision): the batch size (by default
the stage's, ``features.batch_size: null``: 8 for ALIKE; for ViT-S/14 16, 16 and 6 frames at
224x294, 240x320 and 384x512, for ViT-B/14 8), ms and frames/s of
``extract_patch_features`` (resize included); the FLOPs it performs (convolutions and matrix
products, counted by torch's FlopCounterMode, attention added) and the GFLOP/s this achieves; the
rate of a 2048^3 matmul of the same precision, the faster of one measured just before and one
just after the row (so both see the same CPU contention, and a slow moment cannot flatter the
row); and the time over the matmul-bound time of two FLOP counts: the network's (its
plain forward: for ALIKE the full-resolution descriptor map, for DINOv2 the same as executed) and
the executed ones (ALIKE's pooled fast path skips what the patch grid throws away). With
``--rounds K`` the whole table is timed K times over, each row between its own two matmuls, so a
slow spell of the shared CPU (which moves single measurements by 5-10 %) lands on every row alike;
the table gives the medians and the range of the network ratio over the rounds. The table is
printed once every round has run. ``--batch-size 8 16`` gives each case a set of rows per batch
size. With
``--compile`` each precision gets a second row under ``torch.compile`` (``features.compile``;
the compile time is printed, not counted). Then the accuracy cost of both bfloat16 modes against
fp32.

DINOv2 runs with its official weights when the torch hub cache has them and otherwise with random
weights: the speed does not depend on the values, but its accuracy row then only describes
random weights. The CPU may be shared: the load average is printed with the table.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ggd_flow.errors import InputDataError  # noqa: E402
from ggd_flow.features.dinov2 import DINOV2_MODELS, DinoVisionTransformer  # noqa: E402
from ggd_flow.features.extract import (  # noqa: E402
    PRECISIONS,
    Backbone,
    FeatureConfig,
    compile_backbone,
    extract_patch_features,
    for_inference,
    frames_to_input,
    load_backbone,
)
from ggd_flow.features.grid import feature_input_size  # noqa: E402

SHARED_TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum" / "fr2_desk_20" / "rgb"
CASES = (
    ("alike-n", (240, 320)),
    ("alike-n", (384, 512)),
    ("dinov2_vits14", (224, 294)),
    ("dinov2_vits14", (240, 320)),
    ("dinov2_vits14", (384, 512)),
    ("dinov2_vitb14", (240, 320)),
)
PATCH = 14


def sdpa_flops(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
    """FLOPs of CPU scaled-dot-product attention (torch's counter has no entry for the CPU kernel)."""
    batch, heads, queries, depth = query_shape
    return 4 * batch * heads * queries * key_shape[-2] * depth


FLOP_MAPPING = {torch.ops.aten._scaled_dot_product_flash_attention_for_cpu: sdpa_flops}


CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}
"""``cpu`` (with one thread) measures the process's own CPU time: robust when other jobs share the CPU."""


def best_seconds(function, repeats: int, clock: str) -> float:
    function()  # warm-up: oneDNN picks kernels, caches fill
    now = CLOCKS[clock]
    times = []
    for _ in range(repeats):
        start = now()
        function()
        times.append(now() - start)
    return min(times)


def matmul_gflops(dtype: torch.dtype, repeats: int, clock: str) -> float:
    size = 2048
    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    return 2 * size**3 / best_seconds(lambda: a @ b, repeats, clock) / 1e9


def backbone_for_timing(name: str, precision: str) -> tuple[Backbone, bool]:
    """The backbone with its real weights when available, else random weights (timing only)."""
    try:
        return load_backbone(name, precision=precision), True
    except InputDataError:
        torch.manual_seed(0)
        module = DinoVisionTransformer(DINOV2_MODELS[name][0]).eval()
        for parameter_name, parameter in module.named_parameters():
            if parameter_name.endswith(("norm1.weight", "norm2.weight", "norm.weight", "gamma")):
                torch.nn.init.ones_(parameter)  # unit norms and layer scales: every residual branch counts
            elif parameter_name.endswith(("norm1.bias", "norm2.bias", "norm.bias")):
                torch.nn.init.zeros_(parameter)
            else:
                torch.nn.init.normal_(parameter, std=0.02)
        cpu = torch.device("cpu")
        module = for_inference(module, precision, cpu)
        return Backbone(name, module, Path("<random weights>"), "", module.config.embed_dim, cpu, precision), False


def test_frames(size_hw: tuple[int, int], count: int) -> np.ndarray:  # [count, H, W, 3] uint8
    """Real TUM frames resized to ``size_hw`` when ../shared is there, else noise."""
    import cv2

    paths = sorted(SHARED_TUM.glob("*.png"))[:count]
    if len(paths) < count:
        return np.random.default_rng(0).integers(0, 256, (count, *size_hw, 3), dtype=np.uint8)
    return np.stack([cv2.resize(cv2.imread(str(p))[:, :, ::-1], size_hw[::-1], interpolation=cv2.INTER_AREA) for p in paths])


def count_flops(function) -> int:
    with FlopCounterMode(display=False, custom_mapping=FLOP_MAPPING) as counter, torch.inference_mode():
        function()
    return counter.get_total_flops()


def network_flops(backbone: Backbone, frames: np.ndarray) -> int:
    """FLOPs of the network's plain forward on these frames: ALIKE's full-resolution map, DINOv2 as run."""
    if backbone.is_dinov2:
        return count_flops(lambda: extract_patch_features(backbone, frames, PATCH))
    images = frames_to_input(frames, PATCH).to(next(backbone.module.parameters()).dtype)
    return count_flops(lambda: backbone.module(images))


def accuracy_row(exact: np.ndarray, approx: np.ndarray, name: str, size: tuple[int, int], precision: str) -> str:
    exact, approx = exact.reshape(-1, exact.shape[-1]), approx.reshape(-1, approx.shape[-1])
    cosine = (exact * approx).sum(1) / (np.linalg.norm(exact, axis=1) * np.linalg.norm(approx, axis=1))
    relative = np.linalg.norm(approx - exact) / np.linalg.norm(exact)
    return (
        f"| {name} | {size[0]}x{size[1]} | {precision} | {cosine.mean():.5f} | {cosine.min():.4f} | "
        f"{np.abs(approx - exact).max():.4f} | {relative:.4f} |"
    )


@dataclass
class TimedRow:
    """One table row: what is timed, its FLOPs per frame, and one (seconds per frame, matmul GFLOP/s) per round."""

    backbone: str
    frame_size: tuple[int, int]
    batch: int
    label: str
    extract: Callable[[], np.ndarray]
    network_gflop: float
    executed_gflop: float
    matmul_dtype: torch.dtype
    rounds: list[tuple[float, float]] = field(default_factory=list)

    def markdown(self) -> str:
        seconds = float(np.median([s for s, _ in self.rounds]))
        rate = float(np.median([r for _, r in self.rounds]))
        network = [s / (self.network_gflop / r) for s, r in self.rounds]
        executed = [s / (self.executed_gflop / r) for s, r in self.rounds]
        in_h, in_w = feature_input_size(self.frame_size, PATCH)
        return (
            f"| {self.backbone} | {self.frame_size[0]}x{self.frame_size[1]} | {in_h}x{in_w} | {self.batch} | "
            f"{self.label} | {seconds * 1e3:.1f} | {1 / seconds:.1f} | {self.network_gflop:.2f} | "
            f"{self.executed_gflop:.2f} | {self.executed_gflop / seconds:.0f} | {rate:.0f} | "
            f"{float(np.median(network)):.2f} | {float(np.median(executed)):.2f} | {min(network):.2f}–{max(network):.2f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batch-size", type=int, nargs="+", default=[0],
                        help="frames per forward pass, one set of rows each (0: the stage's default for each backbone)")
    parser.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=list(PRECISIONS),
                        help="only these precisions (default: all)")
    parser.add_argument("--repeats", type=int, default=5, help="timed repetitions; the best is reported")
    parser.add_argument("--rounds", type=int, default=1,
                        help="time the whole table this many times over, each row between its own two matmuls; "
                             "the medians are reported, with the range of the ratio to the bound")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall", help="wall time, or CPU time (sets one thread)")
    parser.add_argument("--cases", nargs="*", default=None, metavar="BACKBONE:HxW",
                        help="only these cases, e.g. dinov2_vits14:224x294 (default: all)")
    parser.add_argument("--compile", action="store_true", help="also time each precision under torch.compile")
    args = parser.parse_args()
    if args.clock == "cpu":
        args.threads = 1  # the CPU time of several threads counts their spin-waits too
    if args.threads:
        torch.set_num_threads(args.threads)

    load_before = os.getloadavg()[0]
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch_size if any(args.batch_size) else 'per backbone'}, "
        f"best of {args.repeats}, {args.clock} clock\n"
    )
    accuracy, weights_note, compile_notes, rows = [], {}, [], []
    cases = [(n, hw) for n, hw in CASES if args.cases is None or f"{n}:{hw[0]}x{hw[1]}" in args.cases]
    for (name, size), batch_size in itertools.product(cases, args.batch_size):
        config = FeatureConfig(backbone=name, batch_size=batch_size or None)
        frames = test_frames(size, config.frames_per_batch(size))
        features = {}
        for precision in args.precisions:
            backbone, real = backbone_for_timing(name, precision)
            weights_note[name] = "official" if real else "random (timing only)"
            plain = functools.partial(extract_patch_features, backbone, frames, PATCH)
            executed = count_flops(plain) / len(frames) / 1e9  # compile changes the kernels, not the arithmetic
            network = network_flops(backbone, frames) / len(frames) / 1e9
            variants = [(precision, backbone)]
            if args.compile:
                variants.append((f"{precision} + compile", compile_backbone(backbone, len(frames))))
            for label, timed in variants:
                extract = functools.partial(extract_patch_features, timed, frames, PATCH)
                if timed.compiled_forward is not None:
                    start = time.perf_counter()
                    extract()
                    compile_notes.append(f"{name} {size[0]}x{size[1]} {label}: compiled in {time.perf_counter() - start:.0f} s")
                rows.append(TimedRow(name, size, len(frames), label, extract, network, executed,
                                     torch.float32 if precision == "fp32" else torch.bfloat16))
            features[precision] = plain()
        if size == (240, 320) and batch_size == args.batch_size[0] and "fp32" in features:
            for precision in [p for p in features if p != "fp32"]:
                accuracy.append(accuracy_row(features["fp32"], features[precision], name, size, precision))
    # Rounds go over the whole table, so a slow spell of the shared CPU lands on every row alike.
    for _ in range(args.rounds):
        for row in rows:
            rate_before = matmul_gflops(row.matmul_dtype, args.repeats, args.clock)
            seconds = best_seconds(row.extract, args.repeats, args.clock) / row.batch
            # The bound is the faster of the matmuls just before and just after: one sample can
            # catch a slow moment of the shared CPU, which would flatter the row.
            row.rounds.append((seconds, max(rate_before, matmul_gflops(row.matmul_dtype, args.repeats, args.clock))))
    print(
        "| backbone | frame | input | batch | precision | ms/frame | frames/s | network GFLOP | executed GFLOP | GFLOP/s "
        "| matmul GFLOP/s | × bound (network) | × bound (executed) | × bound (network), range over rounds |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(row.markdown() for row in rows))
    alike = load_backbone("alike-n")
    frames = test_frames((240, 320), FeatureConfig(batch_size=args.batch_size[0] or None).frames_per_batch((240, 320)))
    images = frames_to_input(frames, PATCH)
    with torch.inference_mode():
        full = best_seconds(lambda: alike.module(images), args.repeats, args.clock) / len(frames)
    print(f"\nALIKE-n full-resolution reference forward (descriptor map at 238x308, fp32): {full * 1e3:.1f} ms/frame")
    print("\nbfloat16 against fp32 (per-patch features; cosine per patch, error over all values):\n")
    print("| backbone | frame | precision | mean cosine | min cosine | max abs error | relative L2 error |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(accuracy))
    if compile_notes:
        print("\n" + "; ".join(compile_notes))
    print(f"\nweights: {weights_note}; frames: {'TUM fr2/desk' if SHARED_TUM.exists() else 'random noise'}")
    print(f"load average (1 min) before/after: {load_before:.2f} / {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
