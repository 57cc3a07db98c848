"""Speed of mapping: one optimisation step at 320x240 with 10k visible Gaussians, and whole sequences.

    .venv/bin/python benchmarks/mapping.py [--repeats 10] [--frames 120 900] [--data-dir data/mapping_bench]

1. **Step**: the mapper's full optimisation step (render, L_3DGS, adaptive SSIM, isotropic term, the map's and
   the uncertainty MLP's Adam steps) on benchmarks/mapping_raster.py's "fine" scene (10,000 visible
   Gaussians, 1-3 px) against a keyframe view at 320x240, next to the rasteriser's forward + backward alone
   and a 1024^3 float32 matmul measured between iterations (ratios are comparable across loads), one thread.
2. **Sequences**: the real pipeline through ``evaluate`` on 240x320 toy sequences of the given lengths
   (catalogs/mapping_bench.yaml; tracking and mapping on ground-truth masks, so that flow and masks need not run
   for 900 frames; the map stage's work does not depend on where M comes from). Prints the map step's wall time,
   peak memory, keyframes, steps and Gaussians from its manifest, and the static PSNR from evaluate.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from mapping_raster import FOCAL, HEIGHT, WIDTH, make_scene  # noqa: E402

CATALOG = ROOT / "catalogs" / "mapping_bench.yaml"


def step_timing(repeats: int) -> None:
    import torch

    from ggd_flow.mapping.config import MappingConfig
    from ggd_flow.mapping.gaussians import GaussianMap
    from ggd_flow.mapping.mapper import KeyframeView, Mapper
    from ggd_flow.mapping.rasterize import rasterize

    torch.set_num_threads(1)
    leaves, pose, k = make_scene(3.0)
    pose, k = pose.float(), k.float()
    scene = {name: value.float() for name, value in leaves.items()}
    mapper = Mapper(MappingConfig(iterations_per_keyframe=0), k, (HEIGHT, WIDTH), feature_channels=128)
    generator = torch.Generator().manual_seed(1)
    view = KeyframeView(0, torch.rand(HEIGHT, WIDTH, 3, generator=generator), torch.zeros(HEIGHT, WIDTH, dtype=torch.bool),
                        torch.full((HEIGHT, WIDTH), 2.0), torch.randn(17, 22, 128, generator=generator), pose)
    mapper.add_keyframe(view)
    opacity = scene["opacities"]
    mapper._set_gaussians(GaussianMap(scene["means"], scene["scales"].log(), scene["quats"], torch.log(opacity / (1 - opacity)), scene["colors"]))
    params = {name: value.clone().requires_grad_() for name, value in scene.items()}
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    steps, raster, reference = [], [], []
    for repeat in range(repeats + 2):
        start = time.perf_counter()
        mapper._step(0, "benchmark")
        middle = time.perf_counter()
        out = rasterize(params["means"], params["quats"], params["scales"], params["opacities"], params["colors"], pose, k, WIDTH, HEIGHT)
        (out.rgb.sum() + out.depth.sum()).backward()
        end = time.perf_counter()
        a @ b
        if repeat >= 2:
            steps.append(middle - start)
            raster.append(end - middle)
            reference.append(time.perf_counter() - end)
    med = statistics.median
    print(f"torch {torch.__version__}, 1 thread, load average {os.getloadavg()[0]:.1f}; {WIDTH}x{HEIGHT}, f = {FOCAL} px, "
          f"{len(mapper.gaussians)} Gaussians")
    print("| what | median ms | min ms | / matmul 1024^3 |")
    print("|---|---|---|---|")
    for name, times in (("mapping step (all of it)", steps), ("rasteriser forward + backward", raster), ("matmul 1024^3 float32", reference)):
        print(f"| {name} | {1e3 * med(times):.1f} | {1e3 * min(times):.1f} | {med(times) / med(reference):.2f} |")


def sequence_timing(frame_counts: list[int], data_dir: Path) -> None:
    from ggd_flow.engine.catalog import load_catalog
    from ggd_flow.engine.parallel import run_sequential
    from ggd_flow.engine.runner import Pipeline

    print("\n| sequence | frames | keyframes | steps | Gaussians | map wall s | map peak MiB | track wall s | static PSNR dB |")
    print("|---|---|---|---|---|---|---|---|---|")
    for frames in frame_counts:
        seq = f"toy_bench_{frames}"
        pipeline = Pipeline(load_catalog([ROOT / "catalog.yaml", CATALOG], [], data_dir))
        plan, _ = pipeline.plan(stage="evaluate", seqs=[seq])
        run_sequential(pipeline, plan)
        manifest = json.loads((data_dir / "manifests" / "map" / f"{seq}.json").read_text())
        track = json.loads((data_dir / "manifests" / "track" / f"{seq}.json").read_text())
        row = pipeline.catalog.dataset("metrics", seq).load().iloc[0]
        counts = manifest["counts"]
        print(f"| {seq} | {frames} | {counts['keyframes']} | {counts['steps']} | {counts['gaussians']} | {manifest['wall_s']:.0f} | "
              f"{manifest['peak_rss_mb']:.0f} | {track['wall_s']:.0f} | {row['psnr_static_db']:.2f} |", flush=True)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--frames", type=int, nargs="*", default=[120, 900], choices=[120, 900])
    parser.add_argument("--data-dir", type=Path, default=ROOT / "data" / "mapping_bench")
    args = parser.parse_args()
    step_timing(args.repeats)
    if args.frames:
        sequence_timing(args.frames, args.data_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main())
