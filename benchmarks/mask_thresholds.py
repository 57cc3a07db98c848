"""How much of the masks' error is the decoding (threshold and dilation) and how much the
probabilities themselves: the masks stage's own ``prob`` decoded several ways.

    .venv/bin/python benchmarks/mask_thresholds.py --catalog catalogs/davis.yaml --data-dir DATA \\
        --seqs davis_blackswan davis_dog davis_libby davis_soapbox toy_walker toy_crowd

Needs ``04_masks/{seq}.zarr`` (``ggd-flow ... run --stage masks``). Columns, mean J per sequence:
the stage's ``mask`` (Otsu, nothing-moves rule, dilation ``masks.dilation_radius``); Otsu without
dilation; a fixed threshold of 0.5 with dilation radius 0 and 2; and the best of 19 thresholds
(0.05 ... 0.95) chosen per frame with the ground truth, without dilation: an oracle no decoding of
these probabilities can beat.

A second table splits the stage mask's errors, in % of the ground-truth area: false positives
within 3 px of the object (mostly the dilation ring), further out but touching a true object
(a halo), in blobs touching no object (false detections), and false negatives.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ggd_flow.engine.catalog import load_catalog  # noqa: E402
from ggd_flow.metrics.masks import dilate, jaccard  # noqa: E402
from ggd_flow.motion.postprocess import binarize  # noqa: E402

ORACLE_THRESHOLDS = np.linspace(0.05, 0.95, 19)


def decodings(prob: np.ndarray, stage_mask: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """``prob``, ``stage_mask``, ``gt``: ``[H, W]`` of one frame -> J of each decoding."""
    return {
        "stage mask": jaccard(stage_mask, gt),
        "Otsu, r=0": jaccard(binarize(prob, 0), gt),
        "0.5, r=0": jaccard(prob > 0.5, gt),
        "0.5, r=2": jaccard(dilate(prob > 0.5, 2), gt),
        "oracle threshold, r=0": max(jaccard(prob > t, gt) for t in ORACLE_THRESHOLDS),
    }


def error_anatomy(stage_mask: np.ndarray, gt: np.ndarray) -> dict[str, int]:
    """Pixel counts of one frame's errors (``[H, W]`` bool masks); see the module docstring."""
    false_positive = stage_mask & ~gt
    near = ndimage.distance_transform_edt(~gt) <= 3
    labels, _ = ndimage.label(stage_mask)
    touching = np.isin(labels, np.unique(labels[stage_mask & gt]))  # components that overlap an object
    return {"gt": int(gt.sum()), "FP <= 3 px": int((false_positive & near).sum()),
            "FP halo > 3 px": int((false_positive & ~near & touching).sum()),
            "FP separate": int((false_positive & ~touching).sum()), "FN": int((gt & ~stage_mask).sum())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--catalog", default="catalogs/davis.yaml")
    parser.add_argument("--data-dir", required=True)
    parser.add_argument("--seqs", nargs="+", required=True)
    args = parser.parse_args()
    catalog = load_catalog([Path("catalog.yaml"), Path(args.catalog)], data_dir=Path(args.data_dir))
    rows, anatomy = [], []
    for seq in args.seqs:
        gts = np.asarray(catalog.dataset("gt_masks", seq).load()[:], bool)
        masks = catalog.dataset("masks", seq).load()
        probs, stage_masks = masks["prob"], masks["mask"]
        if probs.shape != gts.shape:
            raise SystemExit(f"{seq}: masks {probs.shape} and gt_masks {gts.shape} differ; re-run the masks stage")
        for index, gt in enumerate(gts):
            prob = np.asarray(probs[index], np.float32)
            stage_mask = np.asarray(stage_masks[index])
            rows.append({"sequence": seq, **decodings(prob, stage_mask, gt)})
            anatomy.append({"sequence": seq, **error_anatomy(stage_mask, gt)})
    table = pd.DataFrame(rows).groupby("sequence", sort=False).mean()
    print(table.to_string(float_format=lambda v: f"{v:.3f}"))
    errors = pd.DataFrame(anatomy).groupby("sequence", sort=False).sum()
    shares = errors.drop(columns="gt").div(errors["gt"], axis=0) * 100
    print("\nstage mask errors, % of the ground-truth area")
    print(shares.to_string(float_format=lambda v: f"{v:.1f}"))


if __name__ == "__main__":
    main()
