"""Mapping quality: static-region PSNR / SSIM of the full method and of the paper's ablations, as a markdown table.

    .venv/bin/python benchmarks/mapping_quality.py [--data-dir data] [--seq NAME ...] [--variants NAME ...]

For every sequence (catalogs/tracking.yaml; by default the toy test sequences, which no mapping setting was
chosen on) and every variant (the catalog's mapping parameters with the changes in VARIANTS), the real
pipeline runs through ``evaluate`` in the data directory: everything up to ``track`` is cached and shared, only
``map`` and ``evaluate`` re-run per variant. Each row is read from ``07_eval/{seq}.parquet`` right after its
run. The full method runs last, so the data directory ends with its outputs. The table is also written to
``07_eval/ablations/mapping.parquet``, which the report shows. About 3-5 minutes per sequence
and variant here (one core each).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import pandas as pd  # noqa: E402
from ablation_tables import save_ablation_table  # noqa: E402

from ggd_flow.engine.catalog import load_catalog  # noqa: E402
from ggd_flow.engine.parallel import run_sequential  # noqa: E402
from ggd_flow.engine.runner import Pipeline  # noqa: E402

CATALOG = ROOT / "catalogs" / "tracking.yaml"
TEST_SEQUENCES = ("toy_test_101", "toy_test_102", "toy_test_103")
VARIANTS = {  # the paper's ablations (Table III), one change each
    "w/o adaptive SSIM": ["mapping.adaptive_ssim=false"],
    "w/o KD-tree fill": ["mapping.knn_fill=false"],
    "w/o uncertainty": ["mapping.uncertainty=false"],
    "w/o masks": ["mapping.masks=none"],
    "full": [],
}


def run_variant(data_dir: Path, seq: str, overrides: list[str]) -> dict:
    pipeline = Pipeline(load_catalog([ROOT / "catalog.yaml", CATALOG], overrides, data_dir))
    plan, _ = pipeline.plan(stage="evaluate", seqs=[seq])
    run_sequential(pipeline, plan)
    return pipeline.catalog.dataset("metrics", seq).load().iloc[0].to_dict()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=ROOT / "data")
    parser.add_argument("--seq", nargs="+", default=list(TEST_SEQUENCES))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args()
    variants = [name for name in args.variants if name != "full"] + (["full"] if "full" in args.variants else [])
    results: dict[tuple[str, str], dict] = {}
    for seq in args.seq:
        for name in variants:
            results[(name, seq)] = run_variant(args.data_dir, seq, VARIANTS[name])
            row = results[(name, seq)]
            print(f"{seq:16s} {name:20s} PSNR {row['psnr_static_db']:.2f} dB  SSIM {row['ssim_static']:.3f}  "
                  f"map {row['map_wall_s']:.0f} s", flush=True)
    print()
    header = "| variant | " + " | ".join(f"{seq} PSNR / SSIM" for seq in args.seq) + " | Avg. PSNR / SSIM | map s (mean) |"
    print(header)
    print("|" + "---|" * (len(args.seq) + 3))
    for name in variants:
        rows = [results[(name, seq)] for seq in args.seq]
        cells = [f"{row['psnr_static_db']:.2f} / {row['ssim_static']:.3f}" for row in rows]
        mean_psnr = sum(row["psnr_static_db"] for row in rows) / len(rows)
        mean_ssim = sum(row["ssim_static"] for row in rows) / len(rows)
        wall = sum(row["map_wall_s"] for row in rows) / len(rows)
        print(f"| {name} | " + " | ".join(cells) + f" | {mean_psnr:.2f} / {mean_ssim:.3f} | {wall:.0f} |")
    print(f"\nstatic pixels: {', '.join(sorted({results[(variants[-1], seq)]['render_mask_source'] for seq in args.seq}))} masks")
    table = pd.DataFrame([{"variant": name, "seq": seq, "psnr_static_db": row["psnr_static_db"], "ssim_static": row["ssim_static"],
                           "map_wall_s": row["map_wall_s"]} for (name, seq), row in results.items()])
    out = save_ablation_table(args.data_dir, "mapping", table)
    print(f"table: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
