"""Depth Anything V2 speed (the depth stage's per-batch call) and the accuracy cost of bfloat16, against a large matmul.

    .venv/bin/python benchmarks/depth.py [--encoder vits] [--frame 240x320] [--input-size 0] [--batch-size 1 4 8]
        [--precisions fp32 bf16] [--repeats 3] [--rounds 1] [--threads 1] [--clock wall]

Times ``predict_depth`` (preprocessing, the network, the resize back to the frame: what the stage runs per batch)
on real TUM fr2/desk frames (noise without ../shared) for each (batch size, precision) and prints one markdown
row each, the way benchmarks/features.py does: ms and frames/s; the network's FLOPs per frame (convolutions,
transposed convolutions, matrix products and attention, counted by torch's FlopCounterMode) and the GFLOP/s
reached; the rate of a 2048^3 matmul of the same precision, the faster of one just before and one just after
the row; and the time over the matmul-bound time of those FLOPs (x bound). With ``--rounds K`` the table is
timed K times over and the medians are printed, with the range of x bound. Then bfloat16 against fp32, for
the relative and the metric head (the same weights).

No official weights can be downloaded here: the weights follow the parity fixture's rule
(``fixture_rule_state_dict``), so the speed is the real network's, but the accuracy rows describe those random
weights only (check again with the real checkpoint: ``--weights FILE``).
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from features import CLOCKS, best_seconds, count_flops, matmul_gflops, test_frames  # noqa: E402

from ggd_flow.depth.config import PRECISIONS  # noqa: E402
from ggd_flow.depth.depth_anything import (  # noqa: E402
    DEPTH_ANYTHING_MODELS,
    DepthAnythingV2,
    build_depth_anything_v2,
    depth_input_size,
    fixture_rule_state_dict,
    frames_to_depth_input,
    predict_depth,
)
from ggd_flow.features.extract import for_inference  # noqa: E402

METRIC_MAX_DEPTH = 20.0  # the Hypersim head's


def accuracy_row(head: str, exact: np.ndarray, approx: np.ndarray, precision: str) -> str:
    """bfloat16 against fp32 over every pixel with fp32 depth > 0 (the relative head's ReLU zeros are left out)."""
    known = exact > 0
    relative = np.abs(approx[known] - exact[known]) / exact[known]
    l2 = np.linalg.norm(approx - exact) / np.linalg.norm(exact)
    return (f"| {head} | {precision} | {np.median(relative):.4f} | {np.percentile(relative, 99):.4f} | {relative.max():.4f} | "
            f"{l2:.4f} | {known.mean():.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--encoder", choices=sorted(DEPTH_ANYTHING_MODELS), default="vits")
    parser.add_argument("--frame", default="240x320", help="frame size HxW (the toy and the default ingest size)")
    parser.add_argument("--input-size", type=int, default=0, help="depth.input_size (0: null, the frames' shorter side)")
    parser.add_argument("--batch-size", type=int, nargs="+", default=[1, 4, 8])
    parser.add_argument("--precisions", nargs="+", choices=PRECISIONS, default=list(PRECISIONS))
    parser.add_argument("--repeats", type=int, default=3, help="timed repetitions; the best is reported")
    parser.add_argument("--rounds", type=int, default=1, help="time the whole table this many times over")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the machine is shared: 1 unless measuring more)")
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall", help="wall time, or CPU time (sets one thread)")
    parser.add_argument("--weights", default=None, help="an official checkpoint (default: the fixture rule's weights)")
    args = parser.parse_args()
    if args.clock == "cpu":
        args.threads = 1  # the CPU time of several threads counts their spin-waits too
    torch.set_num_threads(args.threads)
    frame_hw = tuple(int(side) for side in args.frame.split("x"))
    input_size = args.input_size or None

    if args.weights:
        state = torch.load(args.weights, map_location="cpu", weights_only=True)
    else:
        state = fixture_rule_state_dict(DepthAnythingV2(DEPTH_ANYTHING_MODELS[args.encoder]), 1000)
    models = {"relative": build_depth_anything_v2(args.encoder, state),
              "metric": build_depth_anything_v2(args.encoder, state, max_depth=METRIC_MAX_DEPTH)}
    cpu = torch.device("cpu")
    load_before = os.getloadavg()[0]
    in_h, in_w = depth_input_size(frame_hw, input_size)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.encoder}, frames {frame_hw[0]}x{frame_hw[1]}, "
          f"input {in_h}x{in_w}, best of {args.repeats}, {args.clock} clock\n")

    rows = []
    for precision in args.precisions:
        model = for_inference(models["relative"], precision, cpu)
        dtype = torch.float32 if precision == "fp32" else torch.bfloat16
        for batch in args.batch_size:
            frames = test_frames(frame_hw, batch)
            images = frames_to_depth_input(frames, input_size).to(dtype)
            gflop = count_flops(lambda: model(images)) / batch / 1e9
            rows.append({"precision": precision, "batch": batch, "gflop": gflop, "dtype": dtype, "rounds": [],
                         "run": functools.partial(predict_depth, model, frames, input_size)})
    for _ in range(args.rounds):
        for row in rows:
            rate_before = matmul_gflops(row["dtype"], args.repeats, args.clock)
            seconds = best_seconds(row["run"], args.repeats, args.clock) / row["batch"]
            # The faster of the two matmuls: one sample can catch a slow moment of the shared CPU.
            row["rounds"].append((seconds, max(rate_before, matmul_gflops(row["dtype"], args.repeats, args.clock))))

    print("| encoder | frame | input | batch | precision | ms/frame | frames/s | network GFLOP | GFLOP/s | matmul GFLOP/s "
          "| × bound | × bound, range over rounds |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        seconds = float(np.median([s for s, _ in row["rounds"]]))
        rate = float(np.median([r for _, r in row["rounds"]]))
        bound = [s / (row["gflop"] / r) for s, r in row["rounds"]]
        print(f"| {args.encoder} | {frame_hw[0]}x{frame_hw[1]} | {in_h}x{in_w} | {row['batch']} | {row['precision']} | "
              f"{seconds * 1e3:.1f} | {1 / seconds:.1f} | {row['gflop']:.2f} | {row['gflop'] / seconds:.0f} | {rate:.0f} | "
              f"{float(np.median(bound)):.2f} | {min(bound):.2f}–{max(bound):.2f} |")

    frames = test_frames(frame_hw, 4)
    print("\nbfloat16 against fp32 (per pixel at the frame's size, where fp32 depth > 0):\n")
    print("| head | precision | median relative error | 99th percentile | max | relative L2 error | pixels > 0 |")
    print("|---|---|---|---|---|---|---|")
    for head, module in models.items():
        exact = predict_depth(for_inference(module, "fp32", cpu), frames, input_size)
        for precision in [p for p in args.precisions if p != "fp32"]:
            print(accuracy_row(head, exact, predict_depth(for_inference(module, precision, cpu), frames, input_size), precision))
    print(f"\nweights: {args.weights or 'fixture rule (random)'}; frames: TUM fr2/desk if ../shared is there, else noise")
    print(f"load average (1 min) before/after: {load_before:.2f} / {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
