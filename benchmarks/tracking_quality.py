"""Tracking quality: ATE (Sim(3)-aligned) per sequence and mask source, as a markdown table.

    .venv/bin/python benchmarks/tracking_quality.py [--data-dir data/tracking] [--seq NAME ...] [--variants ...]
        [--masks-params masks.queue_padding=zeros ...]

Runs the pipeline up to the masks on catalogs/tracking.yaml (cached), then tracks every sequence with
each variant (the catalog's tracking parameters with one change) through the same library call the
track stage makes, and scores it with the evaluate stage's ATE. Rows say which sequences chose the
settings (validation) and which did not (test). The rows also go to ``DATA/07_eval/ablations/tracking.parquet``,
which the report shows. ``--masks-params`` runs the masks stage with other settings (use a data directory
of its own for each: the masks are cached per directory).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from ablation_tables import save_ablation_table  # noqa: E402
from ggd_flow.engine.catalog import load_catalog  # noqa: E402
from ggd_flow.geometry import intrinsics_from_attrs  # noqa: E402
from ggd_flow.io.poses import read_poses  # noqa: E402
from ggd_flow.metrics.trajectory import evaluate_trajectory, path_length  # noqa: E402
from ggd_flow.tracking.config import TrackingConfig  # noqa: E402
from ggd_flow.tracking.inputs import prior_depth_frames, static_weight_frames  # noqa: E402
from ggd_flow.tracking.tracker import track_sequence  # noqa: E402

CATALOG = ROOT / "catalogs" / "tracking.yaml"
CROWD_VALIDATION_SEEDS = (1, 2, 3)
"""Seeds of the validation crowds ``crowd_val_{seed}`` (catalogs/tracking.yaml)."""
ROLES = {"toy_walker": "validation", "toy_crowd": "validation", "tum_desk": "real", "composite_one": "real", "composite_crowd": "real",
         **{f"crowd_val_{seed}": "validation" for seed in CROWD_VALIDATION_SEEDS}}
VARIANTS = {
    "gmm": {},
    "gt": {"masks": "gt"},
    "none": {"masks": "none"},
    "gmm+depth_gt": {"depth_prior": "gt"},
    "prob": {"static_weight": "prob"},
}


def track_one(catalog, seq: str, overrides: dict) -> dict | None:
    base = dict(catalog.params.get("tracking", {}))
    config = TrackingConfig.from_params({**base, **overrides})
    torch.set_num_threads(config.threads or len(os.sched_getaffinity(0)))  # as the track stage does
    ds = lambda name: catalog.dataset(name, seq)  # noqa: E731
    if (config.masks == "gt" and not ds("gt_masks").exists()) or (config.depth_prior == "gt" and not ds("gt_depth").exists()):
        return None
    frames = ds("frames").load()
    index = ds("frames_index").load()
    count, height, width = frames.shape[:3]
    masks = ds("masks").load() if config.masks == "gmm" else None
    gt_masks = ds("gt_masks").load() if ds("gt_masks").exists() else None
    gt_depth = ds("gt_depth").load() if ds("gt_depth").exists() else None
    statics = static_weight_frames(config, seq, (count, height, width), masks, gt_masks)
    priors = prior_depth_frames(config, seq, (count, height, width), gt_depth, index["source_file"].tolist())
    started = time.perf_counter()
    result = track_sequence(config, (frames[i] for i in range(count)), statics, intrinsics_from_attrs(dict(frames.attrs)),
                            (height, width), priors)
    seconds = time.perf_counter() - started
    reference = read_poses(ds("gt_poses").filepath)
    ate = evaluate_trajectory(reference, (index["timestamp"].to_numpy(), result.poses), "sim3")
    return {"rmse_cm": 100 * ate["rmse"], "std_cm": 100 * ate["std"], "percent": 100 * ate["rmse"] / path_length(reference[1]),
            "fps": count / seconds, "keyframes": len(result.keyframe_frames)}


SHARED = ROOT.parent / "shared" / "data"
COMPOSITES = {
    "composite_one": ["--objects", "1", "--coverage", "0.12"],
    "composite_crowd": ["--objects", "3", "--coverage", "0.4"],
    **{f"crowd_val_{seed}": ["--objects", "3", "--coverage", "0.4", "--seed", str(seed), "--sequences", "soapbox,blackswan,libby"]
       for seed in CROWD_VALIDATION_SEEDS},
}
"""The ``ggd-flow composite`` options of each DAVIS-on-TUM composite (as in catalogs/composites.yaml). The
validation crowds take their objects from the motion model's DAVIS validation sequences, none of them the
test composites' (breakdance, dog)."""


def ensure_composites(seqs: list[str]) -> None:
    """Write the composites the catalog names but the data folder lacks (they are not made by ingest)."""
    for name, options in COMPOSITES.items():
        folder = ROOT / "data" / "01_raw" / "composites" / name
        if name not in seqs or folder.is_dir():
            continue
        if not SHARED.is_dir():
            sys.exit(f"{name} needs ../shared (the TUM excerpt and DAVIS 2016) to be written; run with --seq to leave it out")
        subprocess.run([sys.executable, "-m", "ggd_flow.cli", "composite", str(folder), "--background", str(SHARED / "tum" / "fr2_desk_20"),
                        "--davis", str(SHARED / "davis2016"), *options], check=True, cwd=ROOT)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default=str(ROOT / "data" / "tracking"))
    parser.add_argument("--seq", nargs="*", help="sequences (default: all of catalogs/tracking.yaml)")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--masks-params", nargs="*", default=[], metavar="KEY=VALUE",
                        help="masks stage settings for this run (e.g. masks.refiner_reach=null)")
    args = parser.parse_args()
    seq_args = [a for s in (args.seq or []) for a in ("--seq", s)]
    param_args = [a for p in args.masks_params for a in ("--params", p)]
    ensure_composites(args.seq or list(COMPOSITES))
    subprocess.run([sys.executable, "-m", "ggd_flow.cli", "--catalog", str(CATALOG), "--data-dir", args.data_dir, "run",
                    "--stage", "masks", *seq_args, *param_args], check=True, cwd=ROOT)
    catalog = load_catalog([ROOT / "catalog.yaml", CATALOG], args.masks_params, Path(args.data_dir))
    seqs = args.seq or list(catalog.sequences)
    print("\n| sequence | role | " + " | ".join(f"{v}: ATE cm (std) / % path" for v in args.variants) + " | keyframes | frames/s |")
    print("|---|---|" + "---|" * len(args.variants) + "---|---|")
    rows = []
    for seq in seqs:
        cells, info = [], None
        for variant in args.variants:
            row = track_one(catalog, seq, VARIANTS[variant])
            if row is None:
                cells.append("n/a")
                continue
            rows.append({"variant": variant, "seq": seq, "ate_rmse_cm": row["rmse_cm"], "ate_std_cm": row["std_cm"],
                         "ate_percent_of_path": row["percent"]})
            info = info or row
            cells.append(f"{row['rmse_cm']:.2f} ({row['std_cm']:.2f}) / {row['percent']:.2f}")
        role = ROLES.get(seq, "test")
        print(f"| {seq} | {role} | " + " | ".join(cells) + f" | {info['keyframes'] if info else '-'} | {info['fps'] if info else 0:.1f} |",
              flush=True)
    if rows:  # the report's ablation section shows it
        print(f"table: {save_ablation_table(Path(args.data_dir), 'tracking', pd.DataFrame(rows))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
