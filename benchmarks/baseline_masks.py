"""Classical motion-mask baseline on DAVIS 2016: DIS flow -> ego-motion residual -> Otsu -> dilation.

Reads the DAVIS frames and annotations directly (resized to long side 320, as ingest does), or with
``--stored`` the ingested frames and ground-truth masks of catalog sequences under ``--data-dir`` (a
sequence without masks, such as the static TUM excerpt, is scored against empty masks, so its
``masked %`` is its false-positive share), runs
the ggd_flow functions and prints J/F per sequence for each configuration given; lists of values
(comma-separated) are swept, the flow being computed once per DIS setting. A DIS setting is a
preset, optionally followed by ``@finest_scale/patch_size/patch_stride`` (``medium@0/6/3`` is the
flow stage's default; plain ``medium`` is OpenCV's preset).

    nice -n 10 .venv/bin/python benchmarks/baseline_masks.py
    nice -n 10 .venv/bin/python benchmarks/baseline_masks.py --dis medium,medium@0/6/3 --radius 0,2
    nice -n 10 .venv/bin/python benchmarks/baseline_masks.py --dis ultrafast,fast,medium \
        --ego-motion homography,fundamental,none --half-cue 0.5,1,2 --radius 0,2,4

The ego-motion sweep of docs/motion_cue.md (plane plus parallax) on the protocol's validation
sequences (data prepared as in docs/gmm.md, "Protocol"):

    nice -n 10 .venv/bin/python benchmarks/baseline_masks.py --ego-motion homography,plane_parallax \
        --data-dir DATA --stored toy_walker,toy_crowd,toy_val_1,tum_desk,toy_static_val_1,toy_static_val_2 --per-sequence

Frame 0 has no flow, so frames 1..N-1 are scored.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from ggd_flow.metrics.masks import sequence_scores, summarise_mask_metrics
from ggd_flow.motion.flow import FlowConfig, FlowEstimator, ego_motion_residual, to_gray
from ggd_flow.motion.postprocess import BinarizeConfig, binarize, classical_motion_prob

DAVIS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "davis2016"


def resize_long_side(image: np.ndarray, long_side: int, interpolation: int) -> np.ndarray:
    """``image: [H, W(, C)]`` resized so that max(H, W) == long_side."""
    scale = long_side / max(image.shape[:2])
    size = (round(image.shape[1] * scale), round(image.shape[0] * scale))
    return cv2.resize(image, size, interpolation=interpolation)


def read_sequence(name: str, long_side: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Grey frames ``[H, W] uint8`` and ground-truth masks ``[H, W] bool`` of one DAVIS sequence."""
    frame_paths = sorted((DAVIS / "JPEGImages" / "480p" / name).glob("*.jpg"))
    grays, masks = [], []
    for path in frame_paths:
        rgb = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        grays.append(to_gray(resize_long_side(rgb, long_side, cv2.INTER_AREA)))
        annotation = cv2.imread(str(DAVIS / "Annotations" / "480p" / name / f"{path.stem}.png"), cv2.IMREAD_GRAYSCALE)
        masks.append(resize_long_side(annotation, long_side, cv2.INTER_NEAREST) > 127)
    return grays, masks


def read_stored(catalog, name: str) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Grey frames and masks of an ingested catalog sequence (empty masks where it has none)."""
    frames = catalog.dataset("frames", name)
    if not frames.exists():
        raise SystemExit(f"{frames.describe()} is missing: run ggd-flow ... run --stage ingest --seq {name} first")
    stack = frames.load()  # [N, H, W, 3] uint8, lazy
    grays = [to_gray(np.asarray(stack[index])) for index in range(stack.shape[0])]
    gt = catalog.dataset("gt_masks", name)
    if not gt.exists():
        return grays, [np.zeros(grays[0].shape, bool)] * len(grays)
    masks = gt.load()
    return grays, [np.asarray(masks[index], bool) for index in range(masks.shape[0])]


def dis_estimator(setting: str) -> FlowEstimator:
    """``'medium'`` -> the preset; ``'medium@0/6/3'`` -> it with finest scale 0, patch 6, stride 3."""
    preset, _, overrides = setting.partition("@")
    return FlowEstimator(preset, *(int(value) for value in overrides.split("/"))) if overrides else FlowEstimator(preset)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dis", default="medium@0/6/3", help="DIS settings, comma-separated (see above)")
    parser.add_argument("--ego-motion", default="homography", help="ego-motion models, comma-separated")
    parser.add_argument("--half-cue", default="0.5", help="classical_motion_prob half_cue values, comma-separated")
    parser.add_argument("--radius", default="2", help="dilation radii, comma-separated")
    parser.add_argument("--min-peak", type=float, default=BinarizeConfig.min_peak, help="BinarizeConfig.min_peak")
    parser.add_argument("--min-separation", type=float, default=BinarizeConfig.min_separation, help="BinarizeConfig.min_separation")
    parser.add_argument("--sequences", default="", help="comma-separated subset (default: all)")
    parser.add_argument("--long-side", type=int, default=320)
    parser.add_argument("--per-sequence", action="store_true", help="print every configuration's per-sequence table")
    parser.add_argument("--stored", default="", help="comma-separated catalog sequences read from --data-dir instead of DAVIS")
    parser.add_argument("--data-dir", default=None, help="with --stored: the pipeline's data folder")
    parser.add_argument("--catalog", nargs="+", default=["catalogs/davis.yaml", "catalogs/masks_protocol.yaml"],
                        help="with --stored: catalogs over catalog.yaml that define those sequences")
    args = parser.parse_args()
    if args.stored:
        if not args.data_dir:
            parser.error("--stored needs --data-dir")
        from ggd_flow.engine.catalog import load_catalog

        catalog = load_catalog([Path("catalog.yaml"), *map(Path, args.catalog)], data_dir=Path(args.data_dir))
        names = args.stored.split(",")
        read = lambda name: read_stored(catalog, name)  # noqa: E731
    elif not DAVIS.exists():
        raise SystemExit(f"DAVIS 2016 not found at {DAVIS}")
    else:
        names = args.sequences.split(",") if args.sequences else sorted(p.name for p in (DAVIS / "JPEGImages" / "480p").iterdir())
        read = lambda name: read_sequence(name, args.long_side)  # noqa: E731
    flows = args.dis.split(",")
    models = args.ego_motion.split(",")
    half_cues = [float(v) for v in args.half_cue.split(",")]
    radii = [int(v) for v in args.radius.split(",")]
    rule = BinarizeConfig(min_peak=args.min_peak, min_separation=args.min_separation)

    tables: dict[tuple, dict[str, pd.DataFrame]] = {}
    flow_seconds = {flow: 0.0 for flow in flows}
    fit_seconds = {model: 0.0 for model in models}
    pairs = 0
    for name in names:
        grays, gts = read(name)
        pairs += len(grays) - 1
        for setting in flows:
            estimator = dis_estimator(setting)
            masks: dict[tuple, list[np.ndarray]] = {}
            for prev_gray, gray in zip(grays[:-1], grays[1:]):
                start = time.perf_counter()
                flow = estimator(prev_gray, gray)
                flow_seconds[setting] += time.perf_counter() - start
                for model in models:
                    start = time.perf_counter()
                    residual, _ = ego_motion_residual(flow, FlowConfig(ego_motion=model))
                    fit_seconds[model] += time.perf_counter() - start
                    for half_cue in half_cues:
                        prob = classical_motion_prob(residual, half_cue)
                        for radius in radii:
                            key = (setting, model, half_cue, radius)
                            masks.setdefault(key, []).append(binarize(prob, radius, rule))
            for key, predicted in masks.items():
                tables.setdefault(key, {})[name] = sequence_scores(predicted, gts[1:], indices=range(1, len(gts)))[0]

    pd.set_option("display.width", 200)
    print(f"{len(names)} sequences, {pairs} frame pairs{'' if args.stored else f' at long side {args.long_side}'}; {rule}")
    for setting, seconds in flow_seconds.items():
        print(f"DIS {setting}: {1000 * seconds / pairs:.1f} ms/pair")
    for model in models:
        print(f"ego-motion {model}: {1000 * fit_seconds[model] / (pairs * len(flows)):.1f} ms/pair (fit + residual)")
    summary_rows = []
    for index, (key, per_sequence) in enumerate(tables.items()):
        summary = summarise_mask_metrics(per_sequence)
        if index == 0 or args.per_sequence:
            print(f"\ndis={key[0]} ego_motion={key[1]} half_cue={key[2]} radius={key[3]}")
            masked = {seq: 100 * table["pred_fraction"].mean() for seq, table in per_sequence.items()}
            summary["masked %"] = summary["sequence"].map(masked)
            print(summary.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        overall = summary.iloc[-1]
        empty = sum(int((table["pred_fraction"] == 0).sum()) for table in per_sequence.values())
        columns = ("dis", "ego_motion", "half_cue", "radius")
        summary_rows.append(dict(zip(columns, key), J=overall.J_mean, F=overall.F_mean, empty_masks=empty))
        if args.stored:  # one mean over sequences with movers would mix in the static ones' J of 1 or 0 per frame
            summary_rows[-1]["masked % (mean)"] = np.mean([100 * t["pred_fraction"].mean() for t in per_sequence.values()])
    print("\nall configurations (mean over sequences; empty_masks: frames given an empty mask):")
    print(pd.DataFrame(summary_rows).to_string(index=False, float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
