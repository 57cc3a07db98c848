"""Speed of the CPU Gaussian rasteriser: ms per forward + backward at 320x240 with 10k visible Gaussians.

    .venv/bin/python benchmarks/mapping_raster.py [--threads 1 2] [--repeats 10] [--scenes fine coarse]

A random scene (seed 0) of 10,000 Gaussians in front of an identity camera (f = 262 px, as TUM's 525 px
at half size): pixel positions uniform over the image, depth uniform in [1, 4] m, world scales set so
that the projected standard deviation is log-uniform in [1, 3] px ("fine") or [1, 5] px ("coarse")
with a log-normal anisotropy (sigma 0.3) per axis, random rotations, opacities uniform in [0.1, 0.9],
colours uniform. Every Gaussian is visible (checked). The loss is sum(rgb) + sum(depth).

For each thread count, iterations alternate with a reference computation, a 1024^3 float32 matmul
(2.1 GFLOP) on the same threads, so the ratio of medians is comparable across machines and loads; the
machine's load average is printed too (the development machine is shared). Times are wall clock
(perf_counter) and, in brackets, this process's CPU time.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WIDTH, HEIGHT, FOCAL, COUNT = 320, 240, 262.0, 10_000
SCENES = {"fine": 3.0, "coarse": 5.0}


def make_scene(max_std_px: float, seed: int = 0):
    import torch

    g = torch.Generator().manual_seed(seed)
    k = torch.tensor([[FOCAL, 0, (WIDTH - 1) / 2], [0, FOCAL, (HEIGHT - 1) / 2], [0, 0, 1]], dtype=torch.float64)
    z = torch.rand(COUNT, generator=g) * 3 + 1
    u = torch.rand(COUNT, generator=g) * WIDTH - 0.5
    v = torch.rand(COUNT, generator=g) * HEIGHT - 0.5
    means = torch.stack([(u - k[0, 2].float()) / FOCAL * z, (v - k[1, 2].float()) / FOCAL * z, z], -1)
    std_px = torch.exp(torch.rand(COUNT, generator=g) * math.log(max_std_px))
    scales = (std_px * z / FOCAL)[:, None] * torch.exp(torch.randn(COUNT, 3, generator=g) * 0.3)
    leaves = {
        "means": means,
        "quats": torch.randn(COUNT, 4, generator=g),
        "scales": scales,
        "opacities": torch.rand(COUNT, generator=g) * 0.8 + 0.1,
        "colors": torch.rand(COUNT, 3, generator=g),
    }
    return leaves, torch.eye(4, dtype=torch.float64), k


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--scenes", nargs="*", default=list(SCENES), choices=list(SCENES))
    args = parser.parse_args()
    import torch

    from ggd_flow.mapping.projection import project_gaussians
    from ggd_flow.mapping.rasterize import BLOCK_ELEMENTS, CHUNK, TILE_SIZE, _layout, rasterize

    print(f"torch {torch.__version__}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; "
          f"tile {TILE_SIZE}x{TILE_SIZE}, chunk {CHUNK}, block {BLOCK_ELEMENTS} slot-pixels")
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    for scene_name in args.scenes:
        leaves, pose, k = make_scene(SCENES[scene_name])
        params = {name: value.clone().requires_grad_() for name, value in leaves.items()}
        with torch.no_grad():
            proj = project_gaussians(
                leaves["means"], leaves["quats"], leaves["scales"], pose, k, WIDTH, HEIGHT, opacities=leaves["opacities"]
            )
            visible = (proj.radii > 0).all(-1)
            assert int(visible.sum()) == COUNT, f"only {int(visible.sum())} of {COUNT} Gaussians are visible"
            layout = _layout(
                proj.means2d, proj.conics, proj.radii, proj.depths, leaves["opacities"], WIDTH, HEIGHT,
                TILE_SIZE, CHUNK, BLOCK_ELEMENTS,
            )
        for threads in args.threads:
            torch.set_num_threads(threads)
            forward, backward, total, cpu, reference = [], [], [], [], []
            for repeat in range(args.repeats + 2):
                start, start_cpu = time.perf_counter(), time.process_time()
                out = rasterize(
                    params["means"], params["quats"], params["scales"], params["opacities"], params["colors"],
                    pose, k, WIDTH, HEIGHT,
                )
                middle = time.perf_counter()
                (out.rgb.sum() + out.depth.sum()).backward()
                end, end_cpu = time.perf_counter(), time.process_time()
                matmul_start = time.perf_counter()
                a @ b
                matmul_time = time.perf_counter() - matmul_start
                if repeat >= 2:  # warm-up
                    forward.append(middle - start)
                    backward.append(end - middle)
                    total.append(end - start)
                    cpu.append(end_cpu - start_cpu)
                    reference.append(matmul_time)
            med = statistics.median
            print(
                f"{scene_name:6s} threads={threads}: forward+backward {1e3 * med(total):6.1f} ms median "
                f"(min {1e3 * min(total):.1f}; forward {1e3 * med(forward):.1f}, backward {1e3 * med(backward):.1f}) "
                f"[cpu {1e3 * med(cpu):.1f} ms] | matmul 1024^3 {1e3 * med(reference):.1f} ms -> "
                f"ratio {med(total) / med(reference):.2f}"
            )
        print(
            f"       {scene_name}: {COUNT} visible Gaussians, {layout.intersections} (Gaussian, tile) pairs, "
            f"{layout.slot_gaussian.shape[0]} chunks, mean alpha {out.alpha.mean().item():.3f}, "
            f"pixels with alpha > 0.99: {(out.alpha > 0.99).double().mean().item():.1%}"
        )
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
