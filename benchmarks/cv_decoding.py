"""Two inference-only levers under the cross-validation protocol (docs/gmm.md, "Thresholds and ensembles"):
other ways to decode the probability, and averaging several GMMs.

Each fold k's model from ``--cv-dir`` (the fold checkpoints of ``gmm_quality.py --folds 7 --refine --out
DIR``, with their refiners) runs causally, with the masks stage's settings, over the fold's test pair, its
validation sequences (the next fold's pair and toy_val_1: what a choice between rows may look at) and the
toy test seeds. Printed per role (validation: mean over the folds' validation sequences; test: each DAVIS
sequence once, by the model that never saw it; toy test: every fold model on every toy test seed), J and F:

* decodings of the final probability: Otsu (the masks stage's rule), hysteresis (Otsu's pixels grown
  into the connected pixels above a lower threshold, a fraction of Otsu's), fixed thresholds, and two
  oracles that pick the threshold with the ground truth, per frame and per sequence (a bound on any
  threshold rule, not a method). Every decoding keeps the nothing-moves rule, the dilation and the
  refiner's support;
* with ``--ensemble NAME=PATTERN`` (a fold checkpoint path with ``{fold}``, e.g. the GMMs of another
  ``gmm_quality.py --folds`` variant, trained on the same folds): the patch logits of the fold model's GMM
  and those GMMs averaged (each with its own queue and mask feedback), then the fold model's refiner and
  the masks stage's decoding. Rows name the members, "base" the ``--cv-dir`` model.

    .venv/bin/python benchmarks/cv_decoding.py --data-dir DATA --cv-dir DATA/07_eval/gmm_cv_refine8_jf \\
        --ensemble gain=DATA/07_eval/gmm_cv_gain/cue_gain_fold{fold}.pt \\
                   wide=DATA/07_eval/gmm_cv_wide/gmm__default__fold{fold}.pt --threads 2
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gmm_quality import add_fold_model_arguments, fold_checkpoint, fold_model_setup, load_sequence  # noqa: E402
from ggd_flow.metrics.masks import boundary_f_measure, dilate, jaccard  # noqa: E402
from ggd_flow.motion.gmm import GMM, stream_logits  # noqa: E402
from ggd_flow.motion.infer import decode_logits, load_gmm, load_refiner  # noqa: E402
from ggd_flow.motion.postprocess import moving_threshold, regions_touching  # noqa: E402
from ggd_flow.motion.protocol import MOVERS_TEST, TOY_VALIDATION, davis_folds  # noqa: E402

ORACLE_THRESHOLDS = np.linspace(0.02, 0.98, 25)
DECODINGS: dict[str, Callable[[np.ndarray, float], np.ndarray]] = {
    "Otsu (stage)": lambda prob, otsu: prob > otsu,
    "hysteresis, low 0.7 Otsu": lambda prob, otsu: hysteresis(prob, otsu, 0.7 * otsu),
    "hysteresis, low 0.5 Otsu": lambda prob, otsu: hysteresis(prob, otsu, 0.5 * otsu),
    "hysteresis, low 0.35 Otsu": lambda prob, otsu: hysteresis(prob, otsu, 0.35 * otsu),
    "fixed 0.5": lambda prob, otsu: prob > 0.5,
    "fixed 0.3": lambda prob, otsu: prob > 0.3,
}
"""Decoding name -> (probability [H, W], the frame's Otsu threshold) -> undilated mask [H, W] bool."""


def hysteresis(prob: np.ndarray, high: float, low: float) -> np.ndarray:
    """``prob [H, W]`` -> the connected regions (8-connected) of ``prob > low`` that hold a pixel above ``high``."""
    assert low <= high, f"the low threshold {low} must not exceed the high one {high}"
    return regions_touching(prob > low, prob > high)


def stage_decision(raw: np.ndarray | None, shape: tuple[int, int], support: np.ndarray | None, radius: int) -> np.ndarray:
    """An undilated mask ``raw [H, W]`` finished as the masks stage finishes its own: dilated, and each region
    kept whole that reaches into the refiner's ``support [H, W]``; None (the nothing-moves rule held): empty."""
    if raw is None:
        return np.zeros(shape, bool)
    mask = dilate(raw, radius)
    return mask if support is None else regions_touching(mask, support)


def decoding_scores(prob: np.ndarray, support: np.ndarray | None, truth: np.ndarray, radius: int) -> dict[str, np.ndarray]:
    """``prob [N, H, W]``, ``support [N, H, W]`` (or None), ``truth [N, H, W]`` -> decoding name -> per-frame
    [J, F] ``[N, 2]``; the oracles' F is that of the threshold with the best J."""
    scores: dict[str, list] = {name: [] for name in DECODINGS}
    grid = np.zeros((len(prob), len(ORACLE_THRESHOLDS), 2))  # per frame and threshold: J, F
    for i, (frame_prob, gt) in enumerate(zip(prob, truth)):
        frame_support = None if support is None else support[i]
        otsu = moving_threshold(frame_prob)  # None: nothing moves, whatever the threshold
        for name, rule in DECODINGS.items():
            mask = stage_decision(None if otsu is None else rule(frame_prob, otsu), gt.shape, frame_support, radius)
            scores[name].append((jaccard(mask, gt), boundary_f_measure(mask, gt)))
        for a, threshold in enumerate(ORACLE_THRESHOLDS):
            mask = stage_decision(None if otsu is None else frame_prob > threshold, gt.shape, frame_support, radius)
            grid[i, a] = jaccard(mask, gt), boundary_f_measure(mask, gt)
    best_per_frame = grid[np.arange(len(prob)), grid[:, :, 0].argmax(1)]
    best_for_sequence = grid[:, grid[:, :, 0].mean(0).argmax()]
    return {**{name: np.array(values) for name, values in scores.items()},
            "oracle per frame": best_per_frame, "oracle per sequence": best_for_sequence}


def averaged_logits(models: list[GMM], features, cues, queue_padding: str):
    """The mean of ``models``' patch logits ``[H', W']`` per frame, each model streaming the same
    ``features`` and ``cues`` (iterables, read once) with its own queue and feedback."""
    feature_copies = itertools.tee(features, len(models))
    cue_copies = itertools.tee(cues, len(models)) if cues is not None else [None] * len(models)
    streams = [stream_logits(model, f, c, queue_padding) for model, f, c in zip(models, feature_copies, cue_copies)]
    for logits in zip(*streams):
        yield torch.stack(logits).mean(0)


def summarise(rows: pd.DataFrame) -> pd.DataFrame:
    """Rows (role, method, sequence, J, F) -> J and F per method and role (mean over sequences)."""
    return rows.groupby(["method", "role"], sort=False)[["J", "F"]].mean().unstack("role")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_fold_model_arguments(parser)
    parser.add_argument("--ensemble", nargs="*", default=[], metavar="NAME=PATTERN",
                        help="GMM checkpoints to average with the fold model's, '{fold}' in the path; each is tried "
                             "alone with the base model, and all together")
    args = parser.parse_args()
    members = dict(item.split("=", 1) for item in args.ensemble)
    if any("{fold}" not in pattern for pattern in members.values()):
        parser.error("every --ensemble path needs '{fold}' where the fold number goes")
    catalog, masks_config = fold_model_setup(args)
    options, radius = masks_config.inference_options(), masks_config.dilation_radius
    combos = [[name] for name in members] + ([list(members)] if len(members) > 1 else [])
    loaded, rows = {}, []
    for k, fold in enumerate(davis_folds(folds=args.folds)):
        path, checkpoint = fold_checkpoint(args, parser, k)
        base, refiner = load_gmm(checkpoint, str(path)), load_refiner(checkpoint, str(path))
        extra = {}
        for name, pattern in members.items():
            source = pattern.format(fold=k)
            extra[name] = load_gmm(torch.load(source, map_location="cpu", weights_only=True), source)
        for role, seqs in (("validation", (*fold.validation, *TOY_VALIDATION)), ("test", fold.test),
                           ("toy test", MOVERS_TEST)):
            for seq in seqs:
                if seq not in loaded:
                    loaded[seq] = load_sequence(catalog, seq)
                sequence = loaded[seq]
                truth = np.asarray(sequence.masks[:], bool)
                for combo in [[]] + combos:
                    models = [base, *(extra[name] for name in combo)]
                    cues = sequence.per_frame("cue") if base.config.cue_channels else None
                    predictions = list(decode_logits(
                        averaged_logits(models, sequence.per_frame("features"), cues, options.queue_padding),
                        tuple(truth.shape[1:]), radius, refiner,
                        {"frames": sequence.per_frame("frames"), "residuals": sequence.per_frame("residual"),
                         "flows": sequence.per_frame("flow")}, options))
                    prob = np.stack([p.prob for p in predictions])
                    support = None if predictions[0].support is None else np.stack([p.support for p in predictions])
                    if combo:
                        scored = {"ensemble base+" + "+".join(combo): decoding_scores(prob, support, truth, radius)["Otsu (stage)"]}
                    else:
                        scored = decoding_scores(prob, support, truth, radius)
                    rows.extend({"fold": k, "role": role, "sequence": seq, "method": method,
                                 "J": values[:, 0].mean(), "F": values[:, 1].mean()} for method, values in scored.items())
        print(f"fold {k} done", flush=True)
    table = pd.DataFrame(rows)
    print("\n" + summarise(table).to_string(float_format=lambda v: f"{v:.3f}"))
    test = table[table.role == "test"]
    print("\ntest, per sequence (J):\n" + test.pivot_table(index="sequence", columns="method", values="J", sort=False)
          .to_string(float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
