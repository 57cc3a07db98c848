"""A GMM/classical combination, measured under the cross-validation protocol: the masks stage's final
probability blended with the classical baseline's, ``(1 - w) * prob + w * classical``, then the stage's
own decision (Otsu, nothing-moves rule, dilation, the refiner's support: ``infer.decide_mask``).

The classical cue wins where the GMM is unsure of a slow or large mover (docs/gmm.md, "Cross-validated
DAVIS": breakdance and camel), and loses on most other sequences, so the weight must be chosen on
validation. For each fold of ``benchmarks/gmm_quality.py --folds 7 --out DIR`` (its saved fold
checkpoints, with their refiners when it ran with ``--refine``), every weight is scored on the fold's
validation sequences (its early-stopping pair and toy_val_1) and on its test sequences (its own DAVIS
pair and the toy test seeds); "chosen on validation" takes, per fold, the weight with the best mean
validation J and reports its test J. DAVIS: mean ± sd over the 14 sequences; toy: over the 7 models.

    .venv/bin/python benchmarks/classical_blend.py --data-dir DATA --cv-dir DATA/07_eval/gmm_cv_refine \\
        --weights 0 0.1 0.2 0.3 0.4 0.5 --threads 2
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from gmm_quality import add_fold_model_arguments, fold_checkpoint, fold_model_setup, load_sequence, spread  # noqa: E402
from ggd_flow.metrics.masks import jaccard  # noqa: E402
from ggd_flow.motion.infer import decide_mask, load_gmm, load_refiner, predict_training_sequence  # noqa: E402
from ggd_flow.motion.postprocess import classical_motion_prob  # noqa: E402
from ggd_flow.motion.protocol import MOVERS_TEST, TOY_VALIDATION, davis_folds  # noqa: E402


def blended_scores(model, refiner, sequence, radius: int, options, weights: list[float]) -> dict[float, float]:
    """Mean J over ``sequence``'s frames of the blend at each weight (one causal pass of the model)."""
    scores = {w: [] for w in weights}
    for index, prediction in enumerate(predict_training_sequence(model, sequence, radius, refiner, options)):
        classical = classical_motion_prob(np.asarray(sequence.residual[index], np.float32))
        truth = np.asarray(sequence.masks[index], bool)
        for w in weights:
            blend = ((1.0 - w) * prediction.prob + w * classical).astype(np.float32)
            scores[w].append(jaccard(decide_mask(blend, radius, prediction.support, options.refiner_regions), truth))
    return {w: float(np.mean(values)) for w, values in scores.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_fold_model_arguments(parser)
    parser.add_argument("--weights", nargs="+", type=float, default=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    parser.add_argument("--only", nargs="+", type=int, default=None, metavar="K",
                        help="score these folds only (e.g. those whose refiner a --refine run has finished)")
    parser.add_argument("--toy-test", nargs="+", default=list(MOVERS_TEST))
    parser.add_argument("--out", default=None, help="parquet of every (fold, role, sequence, weight, J)")
    args = parser.parse_args()
    if any(not 0.0 <= w <= 1.0 for w in args.weights):
        parser.error(f"--weights must lie in [0, 1], got {args.weights}")
    catalog, masks_config = fold_model_setup(args)
    options, radius = masks_config.inference_options(), masks_config.dilation_radius
    rows, cache, refined = [], {}, set()
    for index, fold in enumerate(davis_folds(folds=args.folds)):
        if args.only is not None and index not in args.only:
            continue
        path, checkpoint = fold_checkpoint(args, parser, index)
        model, refiner = load_gmm(checkpoint, str(path)), load_refiner(checkpoint, str(path))
        refined.add(refiner is not None)
        if len(refined) > 1:
            parser.error(f"{path}: some fold checkpoints have a refiner and some do not; pick folds with --only")
        for role, names in (("validation", fold.validation + TOY_VALIDATION), ("test", fold.test + tuple(args.toy_test))):
            for name in names:
                if name not in cache:
                    cache[name] = load_sequence(catalog, name)
                for w, j in blended_scores(model, refiner, cache[name], radius, options, args.weights).items():
                    rows.append({"fold": index, "role": role, "sequence": name, "weight": w, "J": j})
        print(f"fold {index} done", flush=True)
    table = pd.DataFrame(rows)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        table.to_parquet(args.out, index=False)
    validation = table[table.role == "validation"].groupby(["fold", "weight"]).J.mean()
    chosen = {fold: float(validation[fold].idxmax()) for fold in validation.index.get_level_values(0).unique()}
    test = table[table.role == "test"]
    is_davis = test.sequence.str.startswith("davis_")

    def summary(part: pd.DataFrame, label: str) -> dict:
        davis, toy = part[part.sequence.str.startswith("davis_")], part[~part.sequence.str.startswith("davis_")]
        return {"blend": label, "DAVIS CV J": spread(davis.J), "toy test J": spread(toy.groupby("fold").J.mean())}

    summaries = [summary(test[test.weight == w], f"w = {w:g}") for w in args.weights]
    picked = test[[row.weight == chosen[row.fold] for row in test.itertuples()]]
    summaries.append(summary(picked, "w chosen on each fold's validation"))
    print(f"\n{args.variant} ({'with' if refiner is not None else 'without'} refiner), weights chosen per fold: "
          + ", ".join(f"{fold}: {w:g}" for fold, w in chosen.items()))
    print(pd.DataFrame(summaries).to_string(index=False))
    print("\nper DAVIS sequence (J):\n" + test[is_davis].pivot_table(index="sequence", columns="weight", values="J")
          .to_string(float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
