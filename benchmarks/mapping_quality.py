"""Mapping quality: static-region PSNR / SSIM of the full method and of the paper's ablations, as a markdown table.

    .venv/bin/python benchmarks/mapping_quality.py [--data-dir data] [--seq NAME ...] [--variants NAME ...] [--seeds S ...]

For every sequence (catalogs/tracking.yaml; by default the toy test sequences, which no mapping setting was
chosen on) and every variant (the catalog's mapping parameters with the changes in VARIANTS), the real
pipeline runs through ``evaluate`` in the data directory: everything up to ``track`` is cached and shared, only
``map`` and ``evaluate`` re-run per variant (``masks`` and ``track`` too for the masks variants of OTHER_VARIANTS,
which run only when ``--variants`` names them). Each row is read from ``07_eval/{seq}.parquet`` right after its
run. The full method runs last, so the data directory ends with its outputs (of the last seed). With ``--seeds``
every variant maps each sequence once per mapper seed (``mapping.seed``: sampling, view order, the uncertainty
MLP's initial weights), and the table gives the mean and the standard deviation over the seeds; mapping is chaotic
in its inputs (docs/mapping.md), so that spread says which differences between variants mean something. The table
is also written to ``07_eval/ablations/mapping.parquet`` (with ``psnr_static_db_sd`` and ``seeds`` columns when
there are several seeds), which the report shows. About 2 minutes per sequence, variant and seed here.
"""

from __future__ import annotations

import argparse
import statistics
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
OTHER_VARIANTS = {  # not the paper's; run only when named
    f"masks dilation r = {radius}": [f"masks.dilation_radius={radius}"] for radius in (0, 1, 2, 3)
}
ALL_VARIANTS = {**VARIANTS, **OTHER_VARIANTS}


def run_variant(data_dir: Path, seq: str, overrides: list[str]) -> dict:
    pipeline = Pipeline(load_catalog([ROOT / "catalog.yaml", CATALOG], overrides, data_dir))
    plan, _ = pipeline.plan(stage="evaluate", seqs=[seq])
    run_sequential(pipeline, plan)
    return pipeline.catalog.dataset("metrics", seq).load().iloc[0].to_dict()


def mean_and_spread(values: list[float]) -> tuple[float, float | None]:
    """Mean, and the sample standard deviation when there are at least two values."""
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else None)


def spread_text(mean: float, spread: float | None) -> str:
    return f"{mean:.2f}" + (f" ± {spread:.2f}" if spread is not None else "")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", type=Path, default=ROOT / "data")
    parser.add_argument("--seq", nargs="+", default=list(TEST_SEQUENCES))
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(ALL_VARIANTS),
                        help="default: the paper's ablations and the full method")
    parser.add_argument("--seeds", type=int, nargs="+", default=None,
                        help="mapper seeds (mapping.seed): every variant runs once per seed (default: the catalog's seed)")
    args = parser.parse_args()
    variants = [name for name in args.variants if name != "full"] + (["full"] if "full" in args.variants else [])
    seeds: list[int | None] = list(args.seeds) if args.seeds else [None]
    results: dict[tuple[str, str, int | None], dict] = {}
    for seed in seeds:  # seeds outermost: an interrupted run has whole tables for the seeds it finished
        for seq in args.seq:
            for name in variants:
                overrides = ALL_VARIANTS[name] + ([f"mapping.seed={seed}"] if seed is not None else [])
                row = results[(name, seq, seed)] = run_variant(args.data_dir, seq, overrides)
                print(f"{seq:16s} {name:20s} seed {'-' if seed is None else seed} PSNR {row['psnr_static_db']:.2f} dB  "
                      f"SSIM {row['ssim_static']:.3f}  map {row['map_wall_s']:.0f} s", flush=True)
    spread_note = f", mean ± standard deviation over mapper seeds {', '.join(map(str, seeds))}" if len(seeds) > 1 else ""
    print(f"\nPSNR dB / SSIM on static pixels{spread_note}; Avg.: the mean over the sequences (its spread: over the seeds)\n")
    header = "| variant | " + " | ".join(f"{seq} PSNR / SSIM" for seq in args.seq) + " | Avg. PSNR / SSIM | map s (mean) |"
    print(header)
    print("|" + "---|" * (len(args.seq) + 3))
    rows = []
    for name in variants:
        cells = []
        for seq in args.seq:
            runs = [results[(name, seq, seed)] for seed in seeds]
            psnr, psnr_sd = mean_and_spread([run["psnr_static_db"] for run in runs])
            ssim = statistics.fmean(run["ssim_static"] for run in runs)
            cells.append(f"{spread_text(psnr, psnr_sd)} / {ssim:.3f}")
            row = {"variant": name, "seq": seq, "psnr_static_db": psnr, "ssim_static": ssim,
                   "map_wall_s": statistics.fmean(run["map_wall_s"] for run in runs)}
            if psnr_sd is not None:
                row.update(psnr_static_db_sd=psnr_sd, seeds=len(seeds))
            rows.append(row)
        per_seed_mean = [statistics.fmean(results[(name, seq, seed)]["psnr_static_db"] for seq in args.seq) for seed in seeds]
        mean_ssim = statistics.fmean(results[(name, seq, seed)]["ssim_static"] for seq in args.seq for seed in seeds)
        wall = statistics.fmean(results[(name, seq, seed)]["map_wall_s"] for seq in args.seq for seed in seeds)
        print(f"| {name} | " + " | ".join(cells) + f" | {spread_text(*mean_and_spread(per_seed_mean))} / {mean_ssim:.3f} | {wall:.0f} |")
    last = (variants[-1], seeds[-1])
    print(f"\nstatic pixels: {', '.join(sorted({results[(last[0], seq, last[1])]['render_mask_source'] for seq in args.seq}))} masks")
    out = save_ablation_table(args.data_dir, "mapping", pd.DataFrame(rows))
    print(f"table: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
