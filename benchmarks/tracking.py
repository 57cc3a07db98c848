"""Tracking speed and memory: frames/s of the whole track step at 240x320, and how memory grows.

    .venv/bin/python benchmarks/tracking.py [--frames 120 900] [--data-dir data/bench_tracking]

For each length, a toy sequence (seed 201, never used for a decision) is ingested, its masks taken from
the ground truth (the mask source does not change the tracker's work), and the track stage is run
through the engine (``--force``, with one and with two solver threads): frames/s and peak memory come
from the step's manifest. Then the tracker is run in-process to record the resident memory every 100
frames and around the final global optimisation. Speed is also given as a ratio against the time of one DIS flow between two
frames of the same sequence, measured in the same run (the tracker computes about four per frame).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mib() -> float:
    """Current resident memory (MiB) from /proc."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="*", default=[120, 900])
    parser.add_argument("--data-dir", default=str(ROOT / "data" / "bench_tracking"))
    parser.add_argument("--threads", type=int, nargs="*", default=[1, 2], help="torch threads of the solver to time the stage with")
    args = parser.parse_args()
    import torch
    import zarr

    from ggd_flow.engine.catalog import load_catalog
    from ggd_flow.geometry import intrinsics_from_attrs
    from ggd_flow.motion.flow import FlowEstimator, to_gray
    from ggd_flow.tracking.config import TrackingConfig
    from ggd_flow.tracking.tracker import Tracker

    torch.set_num_threads(1)
    data = Path(args.data_dir)
    catalog_file = data / "catalog.yaml"
    data.mkdir(parents=True, exist_ok=True)
    catalog_file.write_text("sequences:\n" + "".join(
        f"  speed_{n}: {{source: toy, seed: 201, frames: {n}, size: [240, 320], movers: 3}}\n" for n in args.frames))
    common = [sys.executable, "-m", "ggd_flow.cli", "--catalog", str(catalog_file), "--data-dir", str(data)]
    subprocess.run(common + ["run", "--stage", "ingest"], check=True, cwd=ROOT, capture_output=True)
    rows = []
    for n in args.frames:
        seq = f"speed_{n}"
        threads_wall = {}
        # Thread counts are compared on the shortest sequence only (more threads are much slower here).
        for threads in sorted(set(args.threads) if n == min(args.frames) else {min(args.threads)}, reverse=True):
            subprocess.run(common + ["--params", "tracking.masks=gt", "--params", f"tracking.threads={threads}", "run", "--only",
                                     "track", "--seq", seq, "--force"], check=True, cwd=ROOT, capture_output=True)
            manifest = json.loads((data / "manifests" / "track" / f"{seq}.json").read_text())
            threads_wall[threads] = float(manifest["wall_s"])
        wall, peak = threads_wall[min(args.threads)], manifest["peak_rss_mb"]

        catalog = load_catalog([ROOT / "catalog.yaml", catalog_file], ["tracking.masks=gt"], data)
        frames = zarr.open_array(str(catalog.dataset("frames", seq).filepath), mode="r")
        masks = zarr.open_array(str(catalog.dataset("gt_masks", seq).filepath), mode="r")
        flow = FlowEstimator("medium", 1)
        grays = [to_gray(frames[i]) for i in range(min(n, 21))]
        started = time.perf_counter()
        for a, b in zip(grays[:-1], grays[1:]):
            flow(a, b)
        flow_s = (time.perf_counter() - started) / (len(grays) - 1)

        tracker = Tracker(TrackingConfig.from_params({**catalog.params["tracking"], "masks": "gt"}),
                          intrinsics_from_attrs(dict(frames.attrs)), frames.shape[1:3])
        memory = []
        started = time.perf_counter()
        for i in range(n):
            tracker.add_frame(frames[i], (~masks[i]).astype(np.float32))
            if (i + 1) % 100 == 0 or i + 1 == n:
                memory.append((i + 1, round(rss_mib())))
        frontend_s = time.perf_counter() - started
        before_backend = rss_mib()
        result = tracker.finish()
        backend_s = time.perf_counter() - started - frontend_s
        rows.append({
            "frames": n, "keyframes": len(result.keyframe_frames), "stage_s": wall, "stage_fps": n / wall, "stage_peak_mib": peak,
            "frontend_s": frontend_s, "finish_s": backend_s, "rss_before_finish_mib": round(before_backend),
            "max_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
            "x_flow": (wall / n) / flow_s, "threads_fps": {t: round(n / w, 1) for t, w in threads_wall.items()}, "flow_ms": 1000 * flow_s, "memory_every_100": memory,
        })
    print("\n| frames | keyframes | track stage s | frames/s | peak MB (manifest) | x one DIS flow per frame | "
          "frontend s | final global step s | RSS before / after it MiB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['frames']} | {r['keyframes']} | {r['stage_s']:.1f} | {r['stage_fps']:.1f} | {r['stage_peak_mib']} | "
              f"{r['x_flow']:.1f} (flow {r['flow_ms']:.1f} ms) | {r['frontend_s']:.1f} | {r['finish_s']:.1f} | "
              f"{r['rss_before_finish_mib']} / {r['max_rss_mib']} |")
    for r in rows:
        print(f"stage frames/s by solver threads, {r['frames']} frames: {r['threads_fps']}")
    for r in rows:
        print(f"resident memory (MiB) after every 100 frames, {r['frames']} frames: {r['memory_every_100']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
