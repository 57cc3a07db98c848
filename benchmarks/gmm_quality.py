"""GMM quality vs baselines, and ablations, on sequences the models never saw.

Cross-validation (``--folds 7``, the protocol of docs/gmm.md, "Protocol"): the 14 DAVIS sequences in
folds of 2 (``ggd_flow.motion.protocol.davis_folds``); for each fold and variant a GMM is trained
on the other DAVIS sequences but the next fold's pair, plus the toy training sequences (``--toy-train``,
default the 8 of catalogs/davis.yaml), early-stopped
on that pair plus toy_val_1, and scored (causally, with the catalog's ``masks:`` settings) on the fold's
own pair and on the toy test seeds (``--toy-test``, default toy_test_101..103, which no decision used).
The table gives DAVIS J and F as mean ± standard deviation over the 14 sequences (each scored by
the one model that never saw it) and toy J and F as mean ± standard deviation over the folds'
models, with the classical baseline and the empty mask on the same sequences:

    nice -n 10 .venv/bin/python benchmarks/gmm_quality.py --catalog catalogs/davis.yaml \
        --catalog catalogs/masks_protocol.yaml --data-dir DATA --folds 7 --minutes 4 --threads 1 \
        --variants "gmm (default)" --out DATA/07_eval/gmm_cv

``--refine`` also trains each fold's pixel refiner on its frozen GMM (as the ``gmm_train`` stage does:
the fold's training sequences, early-stopped on its validation pair) and adds a "<variant> + refiner" row,
the masks stage's default path. ``--reuse`` loads the fold checkpoints an earlier run left in ``--out``
(so a refiner can be added to GMMs trained before). ``--match-steps DIR`` trains each fold for the steps
the baseline's checkpoint of that fold in DIR reached, on the same schedule, so a variant is compared
with the baseline at equal training even when the machine is loaded (``--minutes 0``):

    .venv/bin/python benchmarks/gmm_quality.py ... --folds 7 --minutes 0 --variants "cue / frame median" \
        --match-steps DATA/07_eval/gmm_cv --out DATA/07_eval/gmm_cv_median

``--davis-train N`` trains each fold on N of its 10 DAVIS training sequences (evenly spaced in its list,
the same on every run; validation and test unchanged): a learning curve over the amount of real data.

``--paste-train NAME ...`` adds copy-paste composites (``catalogs/davis_paste.yaml``) to the training
sequences: each fold trains on those whose background and pasted object are both among its own DAVIS
training sequences (``protocol.fold_composites``).

``--only-folds K ...`` trains and scores only those folds: two processes of one thread each (or two
machines) with one ``--out`` each share the folds; copy their checkpoints into one folder and rerun
there with ``--reuse`` for the table over all folds (training is deterministic, so the split does not
change a fold's model beyond float round-off). A run over some folds writes its per-sequence table as
``cv_per_sequence_folds-0-2-4-6.parquet`` (its folds), so it never replaces a whole run's ``cv_per_sequence.parquet``.

Without ``--folds``: the fixed split below, each model scored on its as-trained path (zero queue
padding, unconstrained refiner: ``InferenceOptions()``), as the tables of docs/gmm.md that predate
the protocol were.

Needs the features, flow and gt_masks artifacts of the catalog's sequences (DAVIS + toy; ``--to`` runs a
stage and what it depends on, and flow does not need the features):

    ggd-flow --catalog catalogs/davis.yaml --data-dir DATA run --to flow
    ggd-flow --catalog catalogs/davis.yaml --data-dir DATA run --to features
    nice -n 10 .venv/bin/python benchmarks/gmm_quality.py --catalog catalogs/davis.yaml --data-dir DATA \\
        --minutes 5 --out DATA/07_eval/gmm_quality

Each variant is trained with the catalog's ``gmm:`` settings plus its overrides (capped at
``--minutes`` of wall-clock, early-stopped on the validation split), then run causally over the
DAVIS validation split and over the unseen toy sequences (default: toy_walker and toy_crowd, never
in the training list). Baselines: the classical residual + Otsu mask (from the flow stage's
residual) and the empty mask. Prints one table (J and F, mean over sequences) and writes the
per-frame scores of every method to ``--out/<method>.parquet``. ``--shipped`` also scores the
shipped model, with and without its pixel refiner; ``--refiner-variants`` trains refiners on that
model's frozen GMM (the GMM variants are scored without a refiner, so compare them with
"shipped GMM, no refiner").
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ggd_flow.engine.catalog import load_catalog  # noqa: E402
from ggd_flow.errors import CatalogError  # noqa: E402
from ggd_flow.io.spec import pasted_sequences  # noqa: E402
from ggd_flow.metrics.masks import sequence_scores  # noqa: E402
from ggd_flow.motion.gmm import GMM  # noqa: E402
from ggd_flow.motion.infer import (  # noqa: E402
    InferenceOptions, evaluate_gmm, load_gmm, load_refiner, predict_training_sequence)
from ggd_flow.motion.masks import MasksConfig  # noqa: E402
from ggd_flow.motion.postprocess import binarize, classical_motion_prob  # noqa: E402
from ggd_flow.motion.protocol import MOVERS_TEST, TOY_TRAIN, TOY_VALIDATION, davis_folds, fold_composites  # noqa: E402
from ggd_flow.motion.refine import MaskRefiner  # noqa: E402
from ggd_flow.motion.refine_train import train_refiner  # noqa: E402
from ggd_flow.motion.train import train_gmm  # noqa: E402
from ggd_flow.motion.training_config import GMMTrainingParams  # noqa: E402
from ggd_flow.motion.training_data import TrainingSequence, is_pasted, is_synthetic, load_training_sequence  # noqa: E402

VARIANTS: dict[str, dict] = {
    "gmm (default)": {},
    "L=0": {"queue_length": 0},
    "L=4": {"queue_length": 4},
    "L=12, stride 4": {"queue_stride": 4},
    "no enhancer": {"use_enhancer": False},
    "no entropy": {"lambda_bce": 0.0},
    "no Dice": {"lambda_dice": 0.0},
    "features only (paper)": {"use_cue": False},
    "no mask feedback": {"mask_feedback": False},
    # the floor is the refiner's REFINER_FRAME_FLOOR (0.05 cue units), not tuned
    "cue / frame median": {"cue_median_floor": 0.05},
    # zoom augmentation: half the batches cut to 60-100 % of the grid per side (issue 18's real-clip lever)
    "crop zoom": {"crop_prob": 0.5},
    # speed augmentation of the cue: each clip's cue times a log-uniform factor in [1/3, 1.5] (slower movers)
    "cue gain": {"cue_gain_min": 0.33, "cue_gain_max": 1.5},
    # twice the unrolled mask-feedback frames: the model holds a mover that stands still longer in training
    "feedback 10": {"feedback_steps": 10},
    # with --paste-train: a third of the real clips from the composites (by length they take about two thirds)
    "paste share 1/3": {"paste_fraction": 1 / 3},
}
"""Variant name -> overrides of the catalog's ``gmm:`` block."""

REFINER_VARIANTS: dict[str, tuple[dict, dict]] = {
    "refiner (default)": ({}, {}),
    "refiner (default), seed 1": ({}, {"seed": 1}),
    "refiner, 70 % toy crops": ({}, {"toy_fraction": 0.7}),
    "refiner without RGB": ({"use_rgb": False}, {}),
    "refiner without residual": ({"use_residual": False}, {}),
    "refiner width 32": ({"width": 32}, {}),
    "refiner width 16": ({"width": 16}, {}),  # the default until 2026-12-23: four times the hidden compute
    "refiner, noisy GMM logits": ({}, {"logit_noise": 1.0, "logit_scale": 0.5}),
    "refiner with memory": ({"use_previous": True}, {}),
    "refiner dilations 1-3-9-27": ({"dilations": [1, 3, 9, 27]}, {}),
    # the rule until 2026-12-24: early-stopped and kept on validation J alone
    "refiner select J": ({}, {"select_on": "J"}),
    # all 4000 steps, the best mean of J and boundary F kept (the default rule; it stops at 4000 either way)
    "refiner select JF, patience 8": ({}, {"select_on": "JF", "patience": 8}),
}
"""Refiner variant name -> overrides of the catalog's ``gmm.refiner:`` and ``gmm.refiner_training:`` blocks."""


def load_sequence(catalog, seq: str, pixels: bool = True) -> TrainingSequence:
    """Everything a GMM (and with ``pixels`` its refiner) reads, in memory (the cue too: variants
    without it drop it)."""
    def open_(name):
        return catalog.dataset(name, seq).load()

    return load_training_sequence(seq, open_("features"), open_("gt_masks"), open_("flow"),
                                  open_("frames") if pixels else None,
                                  synthetic=is_synthetic(catalog.sequences[seq]), use_cue=True, dense_flow=pixels,
                                  pasted=is_pasted(catalog.sequences[seq]))


def composite_sources(catalog, names: list[str]) -> dict[str, frozenset[str]]:
    """Composite name -> the DAVIS catalog names its background and pasted objects come from (its entry)."""
    sources = {}
    for name in names:
        parts = pasted_sequences(catalog.sequences.get(name) or {})
        if not parts:
            raise ValueError(f"--paste-train {name}: not a pasted DAVIS composite of the catalog "
                             "(add catalogs/davis_paste.yaml, or entries with a 'paste:' key)")
        sources[name] = frozenset(f"davis_{seq}" for seq in parts)
    return sources


def file_stem(method: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in method)


def add_fold_model_arguments(parser: argparse.ArgumentParser, cv_dir_required: bool = True) -> None:
    """The arguments of the benchmarks that run the fold checkpoints a ``--folds --out`` run left (see
    :func:`fold_model_setup` and :func:`fold_checkpoint`); ``--cv-dir`` optional unless ``cv_dir_required``."""
    parser.add_argument("--catalog", nargs="+", action="extend", default=None,
                        help="catalogs over catalog.yaml (default: catalogs/davis.yaml catalogs/masks_protocol.yaml)")
    parser.add_argument("--data-dir", required=True)
    parser.add_argument("--cv-dir", required=cv_dir_required, help="the --out folder of gmm_quality.py --folds (with --refine for "
                                                        "the refiners), with <variant>_fold<k>.pt")
    parser.add_argument("--variant", default="gmm (default)")
    parser.add_argument("--folds", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--params", nargs="+", default=[], metavar="KEY=VALUE",
                        help="catalog parameters, as ggd-flow's --params (e.g. masks.dilation_radius=0)")


def fold_model_setup(args: argparse.Namespace) -> tuple:
    """Threads set, and (the catalog over catalog.yaml, its ``MasksConfig``) for the arguments of
    :func:`add_fold_model_arguments`."""
    torch.set_num_threads(args.threads)
    catalogs = args.catalog or ["catalogs/davis.yaml", "catalogs/masks_protocol.yaml"]
    catalog = load_catalog([Path("catalog.yaml"), *map(Path, catalogs)], args.params, data_dir=Path(args.data_dir))
    return catalog, MasksConfig.from_params(catalog.params_for(None)["masks"])


def fold_checkpoint(args: argparse.Namespace, parser: argparse.ArgumentParser, fold: int) -> tuple[Path, dict]:
    """Fold ``fold``'s checkpoint in ``args.cv_dir``: (its path, the loaded dict); a missing one stops the
    benchmark with the run that makes it."""
    path = Path(args.cv_dir) / f"{file_stem(args.variant)}_fold{fold}.pt"
    if not path.exists():
        parser.error(f"{path} is missing: run gmm_quality.py --folds {args.folds} --out {args.cv_dir} first")
    return path, torch.load(path, map_location="cpu", weights_only=True)


def score(masks_by_seq: dict[str, list[np.ndarray]], gts: dict[str, TrainingSequence]) -> tuple[pd.DataFrame, dict]:
    """Per-frame table of all sequences and ``{seq: (J_mean, F_mean)}``."""
    tables, means = [], {}
    for seq, masks in masks_by_seq.items():
        table, summary = sequence_scores(masks, (gts[seq].masks[i] for i in range(len(gts[seq]))))
        tables.append(table.assign(sequence=seq))
        means[seq] = (summary["J_mean"], summary["F_mean"])
    return pd.concat(tables, ignore_index=True), means


def gmm_masks(
    model: GMM, sequences: dict[str, TrainingSequence], radius: int, refiner: MaskRefiner | None = None,
    options: InferenceOptions = InferenceOptions(),
) -> dict[str, list[np.ndarray]]:
    return {seq: [p.mask for p in predict_training_sequence(model, data, radius, refiner, options)]
            for seq, data in sequences.items()}


def classical_masks(catalog, sequences: dict[str, TrainingSequence], radius: int) -> dict[str, list[np.ndarray]]:
    """The classical baseline (residual, Otsu, nothing-moves rule, dilation) of each sequence."""
    masks = {}
    for seq, data in sequences.items():
        residual = catalog.dataset("flow", seq).load()["residual"]
        masks[seq] = [binarize(classical_motion_prob(np.asarray(residual[i], np.float32)), radius) for i in range(len(data))]
    return masks


def spread(values) -> str:
    """``mean ± standard deviation`` of ``values`` (population; 0 for one value)."""
    return f"{np.mean(values):.3f} ± {np.std(values):.3f}"


def train_variant(name: str, overrides: dict, train: list[TrainingSequence], val: list[TrainingSequence],
                  minutes: float, radius: int) -> tuple[GMM, dict, float]:
    """One variant trained (``overrides``: a whole ``gmm:`` block), capped at ``minutes``, early-stopped
    on ``val``: the model, its checkpoint and the training minutes."""
    variant = GMMTrainingParams.from_params(overrides)
    model_config = variant.model_config(int(train[0].features.shape[-1]))
    strip = (lambda s: s) if model_config.cue_channels else (lambda s: replace(s, cue=None))
    began = time.monotonic()
    result = train_gmm(model_config, replace(variant.training, max_minutes=minutes), [strip(s) for s in train],
                       lambda m: evaluate_gmm(m, [strip(s) for s in val], radius), {},
                       log=lambda line: print(f"  [{name}] {line}", flush=True))
    return load_gmm({**result.checkpoint}, name), result.checkpoint, (time.monotonic() - began) / 60


def evenly_spaced(names: tuple[str, ...], count: int | None) -> tuple[str, ...]:
    """``count`` of ``names`` spread evenly over the list (its order kept; all of them for None): a fold's
    DAVIS training sequences thinned for a learning curve, the same ones on every run."""
    if count is None:
        return names
    if not 1 <= count <= len(names):
        raise ValueError(f"--davis-train {count}: a fold has {len(names)} DAVIS training sequences; keep 1 to {len(names)}")
    return tuple(names[(i * len(names)) // count] for i in range(count))


def chosen_folds(count: int, only: list[int] | None) -> list[int]:
    """The fold indices a ``--folds count --only-folds only`` run trains and scores (all for None)."""
    if only is None:
        return list(range(count))
    if not only or not all(0 <= k < count for k in only):
        raise ValueError(f"--only-folds {only}: with --folds {count} the fold indices run from 0 to {count - 1}")
    return sorted(set(only))


def per_sequence_file(count: int, only: list[int] | None) -> str:
    """The per-sequence table's file name in ``--out``: a run over some folds names them, so that it never
    replaces the table of a run over all of them in the same folder."""
    chosen = chosen_folds(count, only)
    if len(chosen) == count:
        return "cv_per_sequence.parquet"
    return f"cv_per_sequence_folds-{'-'.join(map(str, chosen))}.parquet"


def cross_validate(args, catalog, params: dict, common: dict, out_dir: Path | None, pasted: dict[str, frozenset[str]]) -> None:
    """Leave-sequences-out cross-validation over DAVIS (see the module docstring): prints one table.
    pasted: :func:`composite_sources` of ``--paste-train``."""
    folds = davis_folds(folds=args.folds)
    davis = [name for fold in folds for name in fold.test]
    data = {s: load_sequence(catalog, s, pixels=args.refine)
            for s in davis + args.toy_train + list(TOY_VALIDATION) + args.toy_test + list(pasted)}
    setup = GMMTrainingParams.from_params(params)
    radius = setup.val_dilation_radius
    options = MasksConfig.from_params(catalog.params_for(None)["masks"]).inference_options()
    toys = {s: data[s] for s in args.toy_test}
    per_sequence = []  # method, fold, sequence, J, F

    def record(method: str, fold: int | None, masks_for: dict) -> None:
        _, means = score(masks_for, data)
        per_sequence.extend({"method": method, "fold": fold, "sequence": seq, "J": j, "F": f} for seq, (j, f) in means.items())

    every = {s: data[s] for s in davis + args.toy_test}
    record("classical (DIS + homography + Otsu)", None, classical_masks(catalog, every, radius))
    record("empty mask", None, {s: [np.zeros(d.masks.shape[1:], bool)] * len(d) for s, d in every.items()})
    chosen, table_file = chosen_folds(args.folds, args.only_folds), per_sequence_file(args.folds, args.only_folds)
    for index, fold in enumerate(folds):
        if index not in chosen:
            continue
        davis_train = evenly_spaced(fold.train, args.davis_train)
        composites = fold_composites(pasted, davis_train)
        if pasted:
            print(f"  fold {index}: {len(composites)} of {len(pasted)} composites train", flush=True)
        train = [data[s] for s in [*davis_train, *composites, *args.toy_train]]
        val = [data[s] for s in fold.validation + TOY_VALIDATION]
        for name in args.variants:
            label = f"{name}, fold {index} (test {', '.join(fold.test)})"
            saved = out_dir / f"{file_stem(name)}_fold{index}.pt" if out_dir else None
            changed = not (args.reuse and saved.exists())  # False: a GMM (and refiner) of an earlier run
            if not changed:
                checkpoint = torch.load(saved, map_location="cpu", weights_only=True)
                model = load_gmm(checkpoint, str(saved))
                print(f"  [{label}] reusing {saved} (best step {checkpoint['best_step']})", flush=True)
            else:
                overrides = {**params, **common, **VARIANTS[name], **({"steps": args.steps} if args.steps else {})}
                if args.match_steps:  # the steps this fold's baseline reached, whatever this machine's speed now
                    baseline = torch.load(Path(args.match_steps) / f"{file_stem(args.match_variant)}_fold{index}.pt",
                                          map_location="cpu", weights_only=True)
                    overrides["max_steps"] = int(baseline["step"])
                model, checkpoint, minutes = train_variant(label, overrides, train, val, args.minutes, radius)
                print(f"  [{label}] {minutes:.1f} min, best step {checkpoint['best_step']}", flush=True)
            if args.refine and "refiner" not in checkpoint:  # as gmm_train: on the frozen GMM, early-stopped on val
                checkpoint = {**checkpoint, "refiner": train_refiner(
                    model, setup.refiner, setup.refiner_training, setup.training, train,
                    lambda refiner: evaluate_gmm(model, val, radius, refiner),
                    log=lambda line: print(f"  [{label}] {line}", flush=True))}
                changed = True
            if saved and changed:  # a reused checkpoint that gained nothing is not written again
                torch.save(checkpoint, saved)
            scored = {**{s: data[s] for s in fold.test}, **toys}
            record(name, index, gmm_masks(model, scored, radius, None, options))
            if args.refine:
                refiner = load_refiner(checkpoint, label)
                record(f"{name} + refiner", index, gmm_masks(model, scored, radius, refiner, options))
            if out_dir:
                pd.DataFrame(per_sequence).to_parquet(out_dir / table_file, index=False)
    table = pd.DataFrame(per_sequence)
    rows = []
    for method, part in table.groupby("method", sort=False):
        real, toy = part[part.sequence.isin(davis)], part[part.sequence.isin(args.toy_test)]
        toy_by_model = toy.groupby("fold", dropna=False)[["J", "F"]].mean()  # one number per model
        rows.append({"method": method, "DAVIS CV J": spread(real.J), "DAVIS CV F": spread(real.F),
                     "DAVIS sequences": real.sequence.nunique(), "toy test J": spread(toy_by_model.J),
                     "toy test F": spread(toy_by_model.F), "models": len(toy_by_model)})
    print("\n" + pd.DataFrame(rows).to_string(index=False))
    print("\nper sequence (J):\n" + table.pivot_table(index="sequence", columns="method", values="J", sort=False)
          .to_string(float_format=lambda v: f"{v:.3f}"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--catalog", nargs="+", action="extend", default=None,
                        help="catalogs over catalog.yaml (repeatable; default: catalogs/davis.yaml catalogs/masks_protocol.yaml)")
    parser.add_argument("--data-dir", required=True)
    parser.add_argument("--minutes", type=float, default=5.0, help="training cap per variant")
    parser.add_argument("--steps", type=int, default=None, help="override gmm.steps")
    parser.add_argument("--toy-test", nargs="+", default=list(MOVERS_TEST))
    parser.add_argument("--toy-train", nargs="+", default=list(TOY_TRAIN),
                        help="with --folds: the toy sequences every fold trains on (default: catalogs/davis.yaml's 8; "
                             "catalogs/toy_wide.yaml adds toy_wide_1..16)")
    parser.add_argument("--davis-train", type=int, default=None, metavar="N",
                        help="with --folds: train each fold on N of its DAVIS training sequences, evenly spaced in its "
                             "list (a learning curve over the amount of real data; default all)")
    parser.add_argument("--paste-train", nargs="+", default=[], metavar="NAME",
                        help="with --folds: copy-paste composites (catalog names or globs, e.g. 'paste_*' of "
                             "catalogs/davis_paste.yaml) that a fold trains on when their background and object are "
                             "among its training sequences")
    parser.add_argument("--folds", type=int, default=0, help="cross-validate over DAVIS in this many folds (0: fixed split)")
    parser.add_argument("--only-folds", nargs="+", type=int, default=None, metavar="K",
                        help="with --folds: train and score only these fold indices (0-based), e.g. to share the folds "
                             "between processes or machines with one --out each; then copy the checkpoints into one "
                             "folder and score all folds there with --reuse")
    parser.add_argument("--variants", nargs="*", default=list(VARIANTS), help="none: baselines (and --shipped) only")
    parser.add_argument("--shipped", default=None, help="also score this shipped checkpoint (.pt), with and without its refiner")
    parser.add_argument("--refiner-variants", nargs="*", default=[], choices=list(REFINER_VARIANTS),
                        help="train these refiners on the --shipped model's GMM (frozen)")
    parser.add_argument("--out", default=None, help="folder for per-frame parquet files (and each variant's checkpoint)")
    parser.add_argument("--refine", action="store_true",
                        help="with --folds: also train each fold's pixel refiner (the catalog's gmm.refiner) and score "
                             "GMM + refiner, the masks stage's default path")
    parser.add_argument("--reuse", action="store_true",
                        help="with --folds and --out: load each fold's checkpoint an earlier run saved there instead "
                             "of training it again (with --refine, its refiner too when it has one)")
    parser.add_argument("--match-steps", default=None, metavar="DIR",
                        help="with --folds: train each fold for as many steps as the --match-variant checkpoint of the "
                             "same fold in DIR (an earlier --out) reached, the schedule unchanged: variants compared "
                             "at equal training however loaded the machine is (use --minutes 0)")
    parser.add_argument("--match-variant", default="gmm (default)", help="the variant whose fold checkpoints --match-steps reads")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="gmm overrides for every variant, e.g. seed=1 (values parsed as YAML)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    catalogs = args.catalog or ["catalogs/davis.yaml", "catalogs/masks_protocol.yaml"]
    catalog = load_catalog([Path("catalog.yaml"), *map(Path, catalogs)], data_dir=Path(args.data_dir))
    params = catalog.params_for(None)["gmm"]
    common = {key: yaml.safe_load(value) for key, value in (item.split("=", 1) for item in args.set)}
    out_dir = Path(args.out) if args.out else None
    if (args.refine or args.reuse or args.match_steps or args.davis_train or args.only_folds or args.paste_train) and not args.folds:
        parser.error("--refine, --reuse, --match-steps, --davis-train, --only-folds and --paste-train go with --folds")
    try:
        chosen_folds(args.folds, args.only_folds)
    except ValueError as error:
        parser.error(str(error))
    if args.reuse and not out_dir:
        parser.error("--reuse needs --out (the folder of the saved fold checkpoints)")
    if out_dir:
        out_dir.mkdir(parents=True, exist_ok=True)
    if args.folds:
        overlap = set(args.toy_train) & {*args.toy_test, *TOY_VALIDATION}
        if overlap:
            parser.error(f"--toy-train names {sorted(overlap)}, which validate or test; train on other sequences")
        unknown = [name for name in args.variants if name not in VARIANTS]
        if unknown:
            parser.error(f"unknown variants {unknown}; known: {list(VARIANTS)}")
        try:
            pasted = composite_sources(catalog, catalog.select_sequences(args.paste_train) if args.paste_train else [])
        except CatalogError as error:
            parser.error(f"--paste-train: {error}")
        except ValueError as error:
            parser.error(str(error))
        cross_validate(args, catalog, params, common, out_dir, pasted)
        return
    setup = GMMTrainingParams.from_params(params)
    train_names, val_names = list(setup.train_sequences), list(setup.val_sequences)
    leaked = set(args.toy_test) & set(train_names)
    assert not leaked, f"toy test sequences {leaked} are in the training split"
    data = {s: load_sequence(catalog, s) for s in train_names + val_names + args.toy_test}
    real_val = [s for s in val_names if not data[s].synthetic]  # toy validation sequences only steer early stopping
    tests = {"DAVIS val": {s: data[s] for s in real_val}, "toy unseen": {s: data[s] for s in args.toy_test}}
    radius = setup.val_dilation_radius
    rows = []

    def report(method: str, masks_for: dict, extra: dict) -> None:
        row = {"method": method, **extra}
        tables = []
        for split, sequences in tests.items():
            table, means = score({s: masks_for[s] for s in sequences}, data)
            row[f"{split} J"] = float(np.mean([m[0] for m in means.values()]))
            row[f"{split} F"] = float(np.mean([m[1] for m in means.values()]))
            tables.append(table.assign(split=split))
        rows.append(row)
        print(pd.DataFrame([row]).to_string(index=False, float_format=lambda v: f"{v:.3f}"), flush=True)
        if out_dir:
            pd.concat(tables).assign(method=method).to_parquet(out_dir / f"{file_stem(method)}.parquet", index=False)

    every = [s for split in tests.values() for s in split]
    report("classical (DIS + homography + Otsu)", classical_masks(catalog, {s: data[s] for s in every}, radius), {})
    report("empty mask", {s: [np.zeros(data[s].masks.shape[1:], bool)] * len(data[s]) for s in every}, {})
    if args.refiner_variants and not args.shipped:
        parser.error("--refiner-variants needs --shipped (the GMM they refine)")
    if args.shipped:
        checkpoint = torch.load(args.shipped, map_location="cpu", weights_only=True)
        shipped = load_gmm(checkpoint, args.shipped)
        refiner = load_refiner(checkpoint, args.shipped)
        tested = {s: data[s] for s in every}
        if refiner is not None:
            report("shipped model (GMM + refiner)", gmm_masks(shipped, tested, radius, refiner),
                   {"train min": float("nan"), "best step": checkpoint["refiner"]["best_step"]})
        report("shipped GMM, no refiner", gmm_masks(shipped, tested, radius),
               {"train min": float("nan"), "best step": checkpoint["best_step"]})
        train = [data[s] for s in train_names]
        val = [data[s] for s in val_names]
        for name in args.refiner_variants:
            architecture, training = REFINER_VARIANTS[name]
            began = time.monotonic()
            entry = train_refiner(shipped, replace(setup.refiner, **architecture), replace(setup.refiner_training, **training),
                                  setup.training, train,
                                  lambda r: evaluate_gmm(shipped, val, radius, r), log=lambda line: print(f"  [{name}] {line}", flush=True))
            minutes = (time.monotonic() - began) / 60
            if out_dir:  # the shipped GMM with this refiner: benchmarks/masks_speed.py --model times it
                torch.save({**checkpoint, "refiner": entry}, out_dir / f"{file_stem(name)}.pt")
            report(name, gmm_masks(shipped, tested, radius, load_refiner({"refiner": entry}, name)),
                   {"train min": minutes, "best step": entry["best_step"]})

    for name in args.variants:
        overrides = {**params, **common, **VARIANTS[name], **({"steps": args.steps} if args.steps else {})}
        model, checkpoint, minutes = train_variant(name, overrides, [data[s] for s in train_names],
                                                   [data[s] for s in val_names], args.minutes, radius)
        if out_dir:
            torch.save(checkpoint, out_dir / f"{file_stem(name)}.pt")
        strip = (lambda s: s) if model.config.cue_channels else (lambda s: replace(s, cue=None))
        tested = {s: strip(data[s]) for s in every}
        alpha = float(model.alpha.detach()) if model.config.use_enhancer else float("nan")
        report(name, gmm_masks(model, tested, radius),
               {"train min": minutes, "best step": checkpoint["best_step"], "alpha": alpha})

    print("\n" + pd.DataFrame(rows).to_string(index=False, float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
