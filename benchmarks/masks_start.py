"""Motion masks on static scenes and at the start of a sequence: the masked share per frame index on
scenes where nothing moves, J and the false-positive share per frame index on sequences with movers,
and how often the nothing-moves rule empties a static frame (docs/gmm.md, "Static scenes and the start").

    ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/masks_protocol.yaml --data-dir DATA run --to flow
    ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/masks_protocol.yaml --data-dir DATA run --to features
    nice -n 10 .venv/bin/python benchmarks/masks_start.py --data-dir DATA --split validation \\
        --variants "before issue 18:queue_padding=zeros,refiner_reach=null" "default:"

The sequences are those of ``ggd_flow.motion.protocol.SPLITS`` (``--split validation`` decides,
``--split test`` only reports). Each variant is the catalog's ``masks:`` block with its overrides
(``name:key=value,...``, values parsed as YAML), run causally with the shipped model (or ``--model``)
on the stored features, flow and frames, exactly as the masks stage runs it. Per variant and
sequence: static scenes give the mean masked share, frames 0-5 one by one, frames >= 12, the share
of empty frames and the share the nothing-moves rule empties (on the final probability; the rest of
the empty frames are emptied by ``masks.refiner_reach``'s rule on the GMM's own probability);
sequences with movers give J (mean, frames 0-11, frames >= 12), boundary F and the false-positive share of
the pixels, and for toy sequences J on the frames where a visible mover stands still (paused) and
on the others (the generator's ``movers.csv``). ``--out`` writes every frame's numbers to a parquet file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ggd_flow.engine.catalog import load_catalog  # noqa: E402
from ggd_flow.io.toy_writer import MOVERS_FILE, toy_folder  # noqa: E402
from ggd_flow.metrics.masks import boundary_f_measure, jaccard  # noqa: E402
from ggd_flow.motion.infer import load_gmm, load_refiner, predict_stored_sequence  # noqa: E402
from ggd_flow.motion.masks import MasksConfig, shipped_model_path  # noqa: E402
from ggd_flow.motion.postprocess import nothing_moves  # noqa: E402
from ggd_flow.motion.protocol import SPLITS  # noqa: E402

START_FRAMES = 6
"""Frames reported one by one (the queue holds padding for the first L = 12)."""
SETTLED = 12
"""First frame whose queue holds no padding (L = 12)."""


def parse_variant(text: str) -> tuple[str, dict]:
    """``"name:key=value,key=value"`` -> (name, overrides of the ``masks:`` block)."""
    name, _, assignments = text.partition(":")
    overrides = {}
    for item in filter(None, assignments.split(",")):
        key, _, value = item.partition("=")
        overrides[key.strip()] = yaml.safe_load(value)
    return name, overrides


def variant_config(masks_params: dict, text: str) -> tuple[str, MasksConfig]:
    """A ``--variants`` entry over the catalog's ``masks:`` block -> (its name, the whole masks settings),
    unknown keys an error; the stage's dilation radius is ``config.dilation_radius``, the rest its options."""
    name, overrides = parse_variant(text)
    return name, MasksConfig.from_params({**masks_params, **overrides})


def frame_rows(predictions, truth) -> list[dict]:
    """One row per frame: masked share, whether the rule empties it, and with ``truth`` ``[N, H, W]``
    bool (or None) its J, boundary F and false-positive share."""
    rows = []
    for index, prediction in enumerate(predictions):
        row = {"index": index, "masked": float(prediction.mask.mean()), "empty": not prediction.mask.any(),
               "rule": nothing_moves(prediction.prob)}
        if truth is not None:
            gt = np.asarray(truth[index], bool)
            row.update(J=jaccard(prediction.mask, gt), F=boundary_f_measure(prediction.mask, gt),
                       FP=float((prediction.mask & ~gt).mean()))
        rows.append(row)
    return rows


def paused_frames(movers_csv: Path, frames: int) -> np.ndarray | None:
    """``[frames]`` bool: a mover in view stands still (a toy sequence's ``movers.csv``); None without the file."""
    if not movers_csv.exists():
        return None
    movers = pd.read_csv(movers_csv)
    standing = movers[(movers.moving == 0) & (movers.visible_pixels > 0)].frame.unique()
    paused = np.zeros(frames, bool)
    paused[standing[standing < frames]] = True
    return paused


def static_summary(table: pd.DataFrame) -> dict:
    start = {f"f{i} %": 100 * table.masked.iloc[i] for i in range(min(START_FRAMES, len(table)))}
    return {"masked %": 100 * table.masked.mean(), **start, f"f>={SETTLED} %": 100 * table.masked.iloc[SETTLED:].mean(),
            "empty frames %": 100 * table["empty"].mean(), "rule empties %": 100 * table.rule.mean()}


def movers_summary(table: pd.DataFrame) -> dict:
    summary = {"J": table.J.mean(), "F": table.F.mean(), f"J f<{SETTLED}": table.J.iloc[:SETTLED].mean(), f"J f>={SETTLED}": table.J.iloc[SETTLED:].mean(),
               "J f0": table.J.iloc[0], "FP %": 100 * table.FP.mean(), f"FP f<{SETTLED} %": 100 * table.FP.iloc[:SETTLED].mean()}
    if "paused" in table:  # toy: a mover in view stands still, or every mover in view moves
        summary.update({"paused frames %": 100 * table.paused.mean(), "J paused": table.J[table.paused].mean(),
                        "J moving": table.J[~table.paused].mean(), "FP paused %": 100 * table.FP[table.paused].mean()})
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--catalog", nargs="+", default=["catalogs/davis.yaml", "catalogs/masks_protocol.yaml"])
    parser.add_argument("--data-dir", required=True)
    parser.add_argument("--split", choices=list(SPLITS), default="validation")
    parser.add_argument("--variants", nargs="+", default=["default:"], help="name:key=value,... over the masks: block")
    parser.add_argument("--model", default=None, help="checkpoint (.pt); default: the shipped model")
    parser.add_argument("--seqs", nargs="*", default=None, help="only these sequences of the split")
    parser.add_argument("--out", default=None, help="parquet file for the per-frame numbers")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    catalog = load_catalog([Path("catalog.yaml"), *map(Path, args.catalog)], data_dir=Path(args.data_dir))
    params = catalog.params_for(None)
    model_path = Path(args.model) if args.model else shipped_model_path(params["features"]["backbone"])
    checkpoint = torch.load(model_path, map_location="cpu", weights_only=True)
    model, refiner = load_gmm(checkpoint, str(model_path)), load_refiner(checkpoint, str(model_path))
    static, movers = SPLITS[args.split]
    chosen = [s for s in static + movers if args.seqs is None or s in args.seqs]

    tables, summaries = [], []
    for text in args.variants:
        name, config = variant_config(params["masks"], text)
        options = config.inference_options()
        for seq in chosen:
            def load(dataset: str):
                return catalog.dataset(dataset, seq).load()

            truth = load("gt_masks") if seq in movers else None
            predictions = predict_stored_sequence(model, refiner, load("frames"), load("features"), load("flow"),
                                                  config.dilation_radius, options=options)
            table = pd.DataFrame(frame_rows(predictions, truth)).assign(variant=name, sequence=seq)
            paused = paused_frames(toy_folder(catalog.data_dir, seq) / MOVERS_FILE, len(table)) if truth is not None else None
            if paused is not None:
                table["paused"] = paused
            tables.append(table)
            summary = static_summary(table) if truth is None else movers_summary(table)
            summaries.append({"variant": name, "sequence": seq, **summary})
            print(pd.DataFrame([summaries[-1]]).to_string(index=False, float_format=lambda v: f"{v:.3f}"), flush=True)

    frame = pd.DataFrame(summaries)
    for kind, names in (("static", static), ("movers", movers)):
        part = frame[frame.sequence.isin(names)].dropna(axis=1, how="all")
        if part.empty:
            continue
        print(f"\n{args.split}, {kind}:")
        print(part.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(part.drop(columns="sequence").groupby("variant", sort=False).mean()
              .to_string(float_format=lambda v: f"{v:.3f}"))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        pd.concat(tables, ignore_index=True).to_parquet(args.out, index=False)


if __name__ == "__main__":
    main()
