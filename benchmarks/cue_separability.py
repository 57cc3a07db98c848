"""How well the motion cue and the motion model rank moving pixels above static ones, per sequence:
the ROC AUC (ground-truth mask pixels against the rest, every frame pooled) of

* the ego-motion residual's magnitude of DIS flow from frame t-k to t, for each ``--baselines`` k (1 is
  the flow stage's cue; a longer baseline adds up a slow mover's motion, and parallax and the
  flow's errors with it),
* with ``--cv-dir`` (the fold checkpoints of ``gmm_quality.py --folds 7 --refine --out DIR``): the final
  probability of the fold model that never saw the sequence, GMM alone and with its refiner, and the
  recall and precision of the masks stage's mask (its settings: Otsu, the rules, dilation).

A model that ranks the pixels worse than its own input cue has lost what the cue knew; one whose mask has a
much lower recall than precision finds part of each mover (docs/gmm.md, "Where the DAVIS number is lost").
Pixels are subsampled every ``--pixel-step`` in each direction; the flow is the flow stage's (the catalog's
``flow:`` block). Run on the data of docs/gmm.md's "Protocol":

    .venv/bin/python benchmarks/cue_separability.py --data-dir DATA --cv-dir DATA/07_eval/gmm_cv_refine8 \\
        --baselines 1 3 6 --threads 2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import mannwhitneyu

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gmm_quality import add_fold_model_arguments, fold_checkpoint, fold_model_setup, load_sequence  # noqa: E402
from ggd_flow.motion.flow import FlowConfig, FlowEstimator, ego_motion_residual, to_gray  # noqa: E402
from ggd_flow.motion.infer import load_gmm, load_refiner, predict_training_sequence  # noqa: E402
from ggd_flow.motion.protocol import davis_folds  # noqa: E402


def roc_auc(positive: np.ndarray, score: np.ndarray) -> float:
    """ROC AUC of ``score [n]`` for the labels ``positive [n] bool``: the Mann-Whitney U of the positives'
    scores against the negatives', over the number of pairs (ties count half); NaN with one class only."""
    assert positive.shape == score.shape and positive.ndim == 1, f"labels {positive.shape} and scores {score.shape} must be one [n]"
    count_pos = int(positive.sum())
    count_neg = len(positive) - count_pos
    if count_pos == 0 or count_neg == 0:
        return float("nan")
    return float(mannwhitneyu(score[positive], score[~positive], method="asymptotic").statistic / (count_pos * count_neg))


def baseline_residual_magnitude(frames: np.ndarray, baseline: int, config: FlowConfig) -> list[np.ndarray]:
    """``frames [N, H, W, 3] uint8`` -> for frames 1..N-1 the residual magnitude ``[H, W]`` (pixels) of the
    flow from frame max(0, t - baseline) to t, with the flow stage's ego-motion model removed."""
    estimator = FlowEstimator.from_config(config)
    gray = [to_gray(frame) for frame in frames]
    magnitudes = []
    for t in range(1, len(gray)):
        residual, _ = ego_motion_residual(estimator(gray[max(0, t - baseline)], gray[t]), config)
        magnitudes.append(np.linalg.norm(residual, axis=-1))
    return magnitudes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_fold_model_arguments(parser, cv_dir_required=False)
    parser.add_argument("--seqs", nargs="+", default=None, help="sequences (default: the 14 DAVIS sequences of the folds)")
    parser.add_argument("--baselines", nargs="+", type=int, default=[1, 3, 6])
    parser.add_argument("--pixel-step", type=int, default=4)
    args = parser.parse_args()
    if any(k < 1 for k in args.baselines) or args.pixel_step < 1:
        parser.error("--baselines and --pixel-step must be >= 1")
    catalog, masks_config = fold_model_setup(args)
    flow_config = FlowConfig.from_params(dict(catalog.params_for(None)["flow"]))
    folds = davis_folds(folds=args.folds)
    fold_of = {name: index for index, fold in enumerate(folds) for name in fold.test}
    step = (slice(None), slice(None, None, args.pixel_step), slice(None, None, args.pixel_step))
    rows = []
    for seq in args.seqs or list(fold_of):
        sequence = load_sequence(catalog, seq)
        truth = np.asarray(sequence.masks[:], bool)
        labels = truth[1:][step].ravel()  # frame 0 has no previous frame
        row = {"sequence": seq}
        for k in args.baselines:
            magnitude = np.stack(baseline_residual_magnitude(np.asarray(sequence.frames[:]), k, flow_config))
            row[f"cue AUC, k={k}"] = roc_auc(labels, magnitude[step].ravel())
        if args.cv_dir and seq in fold_of:
            path, checkpoint = fold_checkpoint(args, parser, fold_of[seq])
            model, refiner = load_gmm(checkpoint, str(path)), load_refiner(checkpoint, str(path))
            for label, used in (("GMM", None), ("GMM + refiner", refiner)):
                predictions = list(predict_training_sequence(model, sequence, masks_config.dilation_radius, used,
                                                             masks_config.inference_options()))
                prob = np.stack([p.prob for p in predictions])
                row[f"{label} AUC"] = roc_auc(labels, prob[1:][step].ravel())
            masks = np.stack([p.mask for p in predictions])  # the masks stage's (with the refiner)
            row["stage recall"] = float((masks & truth).sum() / max(truth.sum(), 1))
            row["stage precision"] = float((masks & truth).sum() / max(masks.sum(), 1))
        rows.append(row)
        print(pd.DataFrame([row]).to_string(index=False, float_format=lambda v: f"{v:.3f}"), flush=True)
    table = pd.DataFrame(rows)
    print("\n" + table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    print("\nmean:\n" + table.drop(columns="sequence").mean().to_string(float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
