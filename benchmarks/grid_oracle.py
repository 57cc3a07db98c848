"""How much J a patch grid allows at all: the ground truth itself, pooled to the grid and decoded
like the GMM's output.

    .venv/bin/python benchmarks/grid_oracle.py --catalog catalogs/davis.yaml --data-dir DATA \\
        --seqs davis_blackswan davis_dog davis_libby davis_soapbox toy_walker toy_crowd
    .venv/bin/python benchmarks/grid_oracle.py --catalog catalogs/davis.yaml catalogs/masks_protocol.yaml \\
        --data-dir DATA --seqs 'davis_*' 'toy_test_*' --patches 14 7 1 --radii 2 0 --mean

Each ground-truth mask is area-averaged onto the patch grid of ``ggd_flow.features.grid`` (the
frame resized to multiples of 14, then ``p x p`` patches), turned into clipped logits, upsampled
bilinearly to the frame size, passed through the sigmoid and binarised exactly as the masks stage
does (Otsu, nothing-moves rule, disk dilation). A model whose patch probabilities were perfect
could not score more than this. Patch size 1 is the frame's own pixels, not pooled: the ground
truth decoded and dilated, the ceiling of any mask the masks stage writes with that radius, a
pixel refiner's included. Prints J per sequence for each patch size and dilation radius (with
``--mean``, also the mean over the DAVIS and over the toy sequences).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ggd_flow.engine.catalog import load_catalog  # noqa: E402
from ggd_flow.features.grid import feature_input_size  # noqa: E402
from ggd_flow.metrics.masks import jaccard  # noqa: E402
from ggd_flow.motion.postprocess import binarize  # noqa: E402
from ggd_flow.motion.gmm import upsample_logits  # noqa: E402


def oracle_j(masks: np.ndarray, patch: int, radius: int) -> float:  # masks: [N, H, W] bool
    frame_hw = masks.shape[1:]
    if patch == 1:  # the pixels themselves: nothing pooled, nothing resampled
        on_grid = torch.from_numpy(masks).float()  # [N, H, W]
    else:
        in_h, in_w = feature_input_size(frame_hw, 14)
        grid = (in_h // patch, in_w // patch)
        on_grid = F.interpolate(torch.from_numpy(masks).float()[:, None], size=grid, mode="area")[:, 0]  # [N, H', W']
    logits = torch.logit(on_grid.clamp(0.02, 0.98))  # a confident model's logits, never infinite
    prob = torch.sigmoid(upsample_logits(logits, frame_hw)).numpy()
    return float(np.mean([jaccard(binarize(p, radius), m) for p, m in zip(prob, masks)]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--catalog", nargs="+", default=["catalogs/davis.yaml"])
    parser.add_argument("--data-dir", required=True)
    parser.add_argument("--seqs", nargs="+", required=True, help="names or glob patterns of the catalog")
    parser.add_argument("--patches", nargs="+", type=int, default=[14, 7])
    parser.add_argument("--radii", nargs="+", type=int, default=[2, 0])
    parser.add_argument("--mean", action="store_true", help="add the mean over davis_* and over toy_* sequences")
    args = parser.parse_args()
    catalog = load_catalog([Path("catalog.yaml"), *map(Path, args.catalog)], data_dir=Path(args.data_dir))
    rows = []
    for seq in catalog.select_sequences(args.seqs):
        masks = np.asarray(catalog.dataset("gt_masks", seq).load()[:], bool)
        for patch in args.patches:
            for radius in args.radii:
                rows.append({"sequence": seq, "patch": patch, "radius": radius, "J": oracle_j(masks, patch, radius)})
    table = pd.DataFrame(rows).pivot_table(index="sequence", columns=["patch", "radius"], values="J")
    if args.mean:
        for prefix in ("davis_", "toy_"):
            chosen = table[table.index.str.startswith(prefix)]
            if len(chosen):
                table.loc[f"mean {prefix}* ({len(chosen)})"] = chosen.mean()
    print(table.to_string(float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
